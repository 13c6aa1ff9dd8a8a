import copy

import numpy as np
import pytest
import torch
from model_factories import make_batch, stats_of

from formats.errors import FormatError
from transdex.inference import Policy, compile_model, save_policy
from transdex.models.registry import build_policy, policy_config


def trained_model(name: str = "transdex"):
    config = policy_config(name, "tiny")
    generator = torch.Generator().manual_seed(0)
    model = build_policy(name, config, generator)
    model.set_normalizer(stats_of(make_batch(4, config.obs_T, config.horizon, generator)))
    return model


def episode_frames(model, num_frames: int, seed: int = 1) -> list[dict[str, np.ndarray]]:
    """One episode of frames (no time axis) as a robot loop would hand them over."""
    window = make_batch(1, num_frames, model.config.horizon, torch.Generator().manual_seed(seed))
    return [
        {
            key: value[0, t].numpy()
            for key, value in window.items()
            if key not in ("action", "arm_action", "hand_action")
        }
        for t in range(num_frames)
    ]


@pytest.mark.parametrize("name", ["transdex", "transdex_no_diff_pred", "dp3"])
def test_cached_and_uncached_steps_give_the_same_actions(name):
    model = trained_model(name)
    cached, uncached = (
        Policy(model, seed=3, action_steps=1),
        Policy(model, seed=3, action_steps=1, cache=False),
    )
    for frame in episode_frames(model, 5):
        a, b = cached.step(frame), uncached.step(frame)
        np.testing.assert_allclose(a.action, b.action, rtol=1e-5, atol=1e-5)


def test_first_chunk_sees_the_first_frame_repeated():
    model = trained_model()
    frame = episode_frames(model, 1)[0]
    chunk = Policy(model, seed=4).step(frame)
    window = {
        key: torch.from_numpy(np.asarray(v, dtype=np.float32) if v.dtype != np.bool_ else v)[
            None, None
        ].expand(1, model.config.obs_T, *v.shape)
        for key, v in frame.items()
    }
    with torch.inference_mode():
        expected = model.predict_action(window, torch.Generator().manual_seed(4)).action[0].numpy()
    np.testing.assert_allclose(chunk.action, expected, rtol=1e-5, atol=1e-5)


def test_a_chunk_every_action_steps_frames_and_reset_restarts():
    model = trained_model()
    policy = Policy(model, seed=5, action_steps=2)
    frames = episode_frames(model, 5)
    chunks = [policy.step(frame) for frame in frames]
    assert [c is not None for c in chunks] == [True, False, True, False, True]
    assert chunks[0].action.shape == (model.config.pred_T, 22) and chunks[2].frame_index == 2
    policy.reset()
    np.testing.assert_array_equal(policy.step(frames[0]).action, chunks[0].action)


def test_checkpoint_round_trip(tmp_path):
    model = trained_model()
    path = tmp_path / "policy.pt"
    save_policy(path, "transdex", model)
    loaded = Policy.from_checkpoint(path, seed=6)
    assert loaded.model.normalizer.fitted
    frame = episode_frames(model, 1)[0]
    np.testing.assert_array_equal(loaded.step(frame).action, Policy(model, seed=6).step(frame).action)


def test_checkpoint_of_another_kind_is_refused(tmp_path):
    path = tmp_path / "encoder.pt"
    trained_model().hand_object_encoder.encoder.save(path)
    with pytest.raises(FormatError, match="kind"):
        Policy.from_checkpoint(path)


def test_a_compiled_model_acts_like_the_eager_one():
    model = trained_model("dp3")
    compiled = compile_model(copy.deepcopy(model))
    eager, fast = Policy(model, seed=3, action_steps=1), Policy(compiled, seed=3, action_steps=1)
    for frame in episode_frames(model, 3):
        np.testing.assert_allclose(fast.step(frame).action, eager.step(frame).action, rtol=1e-5, atol=1e-5)
