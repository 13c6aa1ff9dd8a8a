"""Tests of transdex/training/{policy_dataset,policy}.py on the converted two-episode ``hold_dataset``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import OVERFIT_STEPS, overfit_run, tiny_encoder, tiny_run_config

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError
from transdex import keys
from transdex.inference import Policy
from transdex.models.reconstruction import ReconstructionEncoder
from transdex.models.registry import POLICIES, build_policy, policy_config
from transdex.training.loop import LoopConfig
from transdex.training.metrics import read_metrics
from transdex.training.policy import policy_train_config, train_policy, validation_loss
from transdex.training.policy_dataset import PolicyWindows, WindowSpec, observation_keys, open_arrays
from transdex.training.sampler import train_val_split

pytestmark = pytest.mark.usefixtures("one_thread")


def test_windows_follow_the_policy_contract(hold_dataset: Path):
    reader = DatasetReader.open(hold_dataset)
    for name in ("transdex", "dp3"):
        config = policy_config(name, "tiny")
        spec = WindowSpec.for_policy(config)
        windows = PolicyWindows.build(reader, open_arrays(reader, observation_keys(config)), spec)
        lazy = PolicyWindows.build(reader, open_arrays(reader, observation_keys(config), "lazy"), spec)
        batch, read_lazily = windows.batch([0, 3, len(windows) - 1]), lazy.batch([0, 3, len(windows) - 1])
        assert set(batch) == set(observation_keys(config)) | {keys.ACTION, keys.ARM_ACTION, keys.HAND_ACTION}
        for key, value in batch.items():
            frames = (
                config.horizon if key in (keys.ACTION, keys.ARM_ACTION, keys.HAND_ACTION) else config.obs_T
            )
            assert value.shape[:2] == (3, frames), key
            assert torch.equal(value, read_lazily[key]), key
        assert batch[keys.ARM_ACTION].shape[-1] == 6 and batch[keys.HAND_ACTION].shape[-1] == 16
        assert all(v.dtype == torch.bool for k, v in batch.items() if k == keys.TACTILE_POINTS_MASK)
        # The first window of episode 0 repeats frame 0 for its missing past.
        np.testing.assert_array_equal(windows.table[0, : config.obs_T], 0)
        assert windows.sample_episodes[0] == 0 and windows.sample_episodes[-1] == 1


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_every_policy_trains_and_writes_its_run(name: str, hold_dataset: Path, tmp_path: Path):
    config = tiny_run_config(name, tiny_encoder(tmp_path / "encoder.pt"), total_steps=2, log_every=1)
    summary = train_policy(config, hold_dataset, tmp_path / "run")
    records = read_metrics(summary.metrics_path)
    assert [r["step"] for r in records] == [1, 2]
    assert all(np.isfinite(r["loss"]) and np.isfinite(r["val_loss"]) for r in records)
    assert (
        summary.train_episodes
        and summary.val_episodes
        and not set(summary.train_episodes) & set(summary.val_episodes)
    )
    for path in (summary.checkpoint_path, summary.policy_path, summary.plot_path, summary.config_path):
        assert path.is_file(), path
    assert json.loads(summary.config_path.read_text())["policy"] == name
    policy = Policy.from_checkpoint(summary.policy_path)  # the robot loop's reader of policy.pt
    arrays = open_arrays(
        DatasetReader.open(hold_dataset), observation_keys(policy.model.config)
    )  # derived keys too
    chunk = policy.step({key: value[0] for key, value in arrays.items() if key != keys.ACTION})
    assert chunk.action.shape == (policy.model.config.pred_T, 22) and np.isfinite(chunk.action).all()


def test_resume_continues_the_same_loss_curve(hold_dataset: Path, tmp_path: Path):
    config = tiny_run_config("dp3", tiny_encoder(tmp_path / "encoder.pt"), total_steps=6, log_every=1)
    straight = train_policy(config, hold_dataset, tmp_path / "straight")
    train_policy(config, hold_dataset, tmp_path / "resumed", max_steps=3)
    resumed = train_policy(None, hold_dataset, tmp_path / "resumed", resume=True)
    assert resumed.start_step == 3 and resumed.step == 6
    assert read_metrics(resumed.metrics_path) == [
        {**r, "samples_per_s": s["samples_per_s"]}
        for r, s in zip(read_metrics(straight.metrics_path), read_metrics(resumed.metrics_path))
    ]
    assert resumed.weights_sha256 == straight.weights_sha256
    # policy.pt holds the weights' moving average, which the checkpoint carries across the resume.
    exported = [Policy.from_checkpoint(run.policy_path).model.state_dict() for run in (straight, resumed)]
    for name, value in exported[0].items():
        torch.testing.assert_close(exported[1][name], value, rtol=0, atol=0)
    trained = torch.load(straight.checkpoint_path, weights_only=True)
    assert trained["ema_state_dict"] and any(
        not torch.equal(trained["state_dict"][k], v) for k, v in trained["ema_state_dict"].items()
    )


def test_val_loss_scores_the_weights_of_its_step(hold_dataset: Path, tmp_path: Path):
    """Validation is the loop's hook after the update (and the EMA's): the last record's val_loss is that of
    the exported policy.pt, not of the weights one update older."""
    config = tiny_run_config("dp3", tmp_path / "encoder.pt", total_steps=3, log_every=1)
    summary = train_policy(config, hold_dataset, tmp_path / "run")
    model = Policy.from_checkpoint(summary.policy_path).model
    reader = DatasetReader.open(hold_dataset)
    val = PolicyWindows.build(
        reader,
        open_arrays(reader, observation_keys(model.config)),
        WindowSpec.for_policy(model.config),
        train_val_split(reader.num_episodes, config.data.val_ratio, config.data.split_seed),
    )
    samples = val.evenly_spaced(config.data.max_val_samples)
    scored = validation_loss(model, val, samples, config.loop.batch_size, torch.device("cpu"))
    assert read_metrics(summary.metrics_path)[-1]["val_loss"] == scored


def test_tiny_overfit_lowers_the_training_loss(hold_dataset: Path, tmp_path_factory: pytest.TempPathFactory):
    run = overfit_run(tmp_path_factory.getbasetemp(), hold_dataset)
    losses = [r["loss"] for r in read_metrics(run / "metrics.jsonl")]
    assert len(losses) == OVERFIT_STEPS
    assert np.mean(losses[-5:]) < 0.3 * np.mean(losses[:5])


def test_configs_are_checked(hold_dataset: Path, tmp_path: Path):
    with pytest.raises(ConfigError, match="pretrained_encoder: missing for transdex"):
        policy_train_config("transdex", "tiny")
    with pytest.raises(ConfigError, match="pretrained_encoder: given for dp3"):
        policy_train_config("dp3", "tiny", tmp_path / "encoder.pt")
    with pytest.raises(ConfigError, match="preset"):
        policy_train_config("dp3", "fast")  # the baselines have no fast preset
    with pytest.raises(ConfigError, match="policy"):
        policy_train_config("dp4", "tiny")
    config = dataclasses.replace(policy_train_config("dp3", "tiny"), model_overrides=("horizon=16",))
    assert config.model_config().horizon == 16
    with pytest.raises(ConfigError, match="config"):
        train_policy(None, hold_dataset, tmp_path / "none")
    with pytest.raises(ConfigError, match="differs"):  # resuming with another config
        base = tiny_run_config("dp3", tmp_path / "encoder.pt", total_steps=2)
        train_policy(base, hold_dataset, tmp_path / "run", max_steps=1)
        train_policy(
            dataclasses.replace(base, loop=LoopConfig(total_steps=3, batch_size=4)),
            hold_dataset,
            tmp_path / "run",
            resume=True,
        )


def test_the_policy_takes_the_encoders_architecture_from_its_file(hold_dataset: Path, tmp_path: Path):
    """An encoder.pt of another pre-training preset than the policy preset's own fits: the policy builds its
    hand-object encoder from the file's architecture (and loads its weights)."""
    other = dataclasses.replace(policy_config("transdex", "tiny").encoder, embed_dim=48, depth=2)
    encoder = ReconstructionEncoder(other)
    encoder.save(tmp_path / "encoder.pt")
    config = tiny_run_config("transdex", tmp_path / "encoder.pt", total_steps=1)
    summary = train_policy(config, hold_dataset, tmp_path / "run")
    policy = Policy.from_checkpoint(summary.policy_path).model
    assert policy.config.encoder == other
    for name, value in encoder.state_dict().items():  # frozen: still the file's weights after training
        torch.testing.assert_close(policy.hand_object_encoder.encoder.state_dict()[name], value)


def test_an_encoder_that_does_not_fit_names_the_differing_fields(tmp_path: Path):
    other = dataclasses.replace(policy_config("transdex", "tiny").encoder, embed_dim=48)
    ReconstructionEncoder(other).save(tmp_path / "encoder.pt")
    model = build_policy("transdex", policy_config("transdex", "tiny"))
    with pytest.raises(ConfigError) as error:
        model.load_pretrained_encoder(str(tmp_path / "encoder.pt"))
    assert "embed_dim 48, expected 32" in str(error.value) and "ReconstructionConfig(" not in str(error.value)
