import pytest
import torch
from model_factories import make_batch, stats_of

from transdex.models.interface import PolicyConfig, PolicyModel
from transdex.models.registry import POLICIES, build_policy, policy_config

NAMES = sorted(POLICIES)


def tiny_policy(name: str, seed: int = 0):
    config = policy_config(name, "tiny")
    generator = torch.Generator().manual_seed(seed)
    policy = build_policy(name, config, generator)
    batch = make_batch(4, config.obs_T, config.horizon, generator)
    policy.set_normalizer(stats_of(batch))
    return policy, batch


@pytest.mark.parametrize("name", NAMES)
def test_loss_and_action_shapes(name):
    policy, batch = tiny_policy(name)
    out = policy.compute_loss(batch, torch.Generator().manual_seed(1))
    assert out.loss.shape == () and torch.isfinite(out.loss)
    actions = policy.predict_action(batch, torch.Generator().manual_seed(2))
    pred_T = policy.config.pred_T
    assert actions.arm_action.shape == (4, pred_T, 6)
    assert actions.hand_action.shape == (4, pred_T, 16)
    torch.testing.assert_close(actions.action, torch.cat([actions.arm_action, actions.hand_action], -1))


@pytest.mark.parametrize("name", NAMES)
def test_every_policy_follows_the_interface(name):
    """One interface (models/interface.py): pred_T executed actions of a horizon from action_offset on."""
    policy, _ = tiny_policy(name)
    config = policy.config
    assert isinstance(config, PolicyConfig) and isinstance(policy, PolicyModel)
    assert config.observation_keys == tuple(sorted(set(config.observation_keys)))
    assert 1 <= config.pred_T <= config.horizon - config.action_offset
    assert config.arm_dim + config.hand_dim == config.state_dim


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_actions(name):
    policy, batch = tiny_policy(name)
    first = policy.predict_action(batch, torch.Generator().manual_seed(3)).action
    assert torch.equal(first, policy.predict_action(batch, torch.Generator().manual_seed(3)).action)


@pytest.mark.parametrize("name", NAMES)
def test_tiny_overfit(name):
    """A few fixed windows are memorised: the arm MSE (or the diffusion MSE) falls below 10 % of its start."""
    policy, batch = tiny_policy(name)
    optimizer = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=3e-3)

    def evaluate():
        out = policy.compute_loss(batch, torch.Generator().manual_seed(7))  # fixed noise and steps
        return (out.arm_loss if getattr(policy.config, "differentiated", False) else out.hand_loss).item()

    start = evaluate()
    train_generator = torch.Generator().manual_seed(8)
    for _ in range(100):
        optimizer.zero_grad()
        policy.compute_loss(batch, train_generator).loss.backward()
        optimizer.step()
    assert evaluate() < 0.1 * start


def test_frozen_encoder_gets_no_gradient():
    policy, batch = tiny_policy("transdex")
    policy.train()
    assert not policy.hand_object_encoder.encoder.training
    policy.compute_loss(batch).loss.backward()
    assert all(p.grad is None for p in policy.hand_object_encoder.encoder.parameters())
    assert all(p.grad is not None for p in policy.hand_object_encoder.adapter.parameters())


def test_no_pretrain_trains_the_encoder():
    policy, batch = tiny_policy("transdex_no_pretrain")
    policy.compute_loss(batch).loss.backward()
    assert any(
        p.grad is not None and p.grad.abs().sum() > 0 for p in policy.hand_object_encoder.encoder.parameters()
    )


def test_no_tactile_ignores_touch():
    policy, batch = tiny_policy("transdex_no_tactile")
    touched = dict(batch, force_image=batch["force_image"] * 5, tactile_points=batch["tactile_points"] + 1)
    for key in ("force_image", "tactile_points", "tactile_points_mask"):
        touched.pop(key)
    a = policy.predict_action(batch, torch.Generator().manual_seed(4)).action
    assert torch.equal(a, policy.predict_action(touched, torch.Generator().manual_seed(4)).action)


def test_weights_come_from_the_generator():
    a, _ = tiny_policy("dp3", seed=5)
    b, _ = tiny_policy("dp3", seed=5)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_the_pretrained_encoder_sees_its_own_point_count():
    """The tiny preset's encoder was pre-trained on 64 points; a 1024-point hand-object cloud is reduced to 64
    by FPS inside the policy (the same features as the 64-point cloud), and a smaller cloud is refused."""
    from transdex.geometry.grouping import batched_farthest_point_sample, gather_points

    policy, _ = tiny_policy("transdex")
    encoder = policy.hand_object_encoder.eval()
    count = encoder.encoder.config.num_points
    cloud = torch.randn(2, 1024, 3, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        dense = encoder(cloud)
        reduced = encoder(gather_points(cloud, batched_farthest_point_sample(cloud, count)))
    torch.testing.assert_close(dense, reduced)
    with pytest.raises(ValueError, match=f"expected at least the pre-trained encoder's num_points {count}"):
        encoder(cloud[:, : count - 1])


def test_the_no_tactile_ablation_reads_the_vision_only_crop():
    """transdex_no_tactile's hand-object encoder reads P_ho^v (the crop alone), never P_ho, whose taxel points
    would leak the touch it is meant to go without."""
    from transdex import keys
    from transdex.training.policy_dataset import observation_keys

    reads = observation_keys(policy_config("transdex_no_tactile", "tiny"))
    assert keys.HAND_OBJECT_CLOUD_VISION in reads and keys.HAND_OBJECT_CLOUD not in reads
    assert keys.HAND_OBJECT_CLOUD in observation_keys(policy_config("transdex", "tiny"))
    policy, batch = tiny_policy("transdex_no_tactile")
    base = policy.encode_frames({k: batch[k] for k in reads}).tokens
    other = torch.randn(
        batch[keys.HAND_OBJECT_CLOUD_VISION].shape, generator=torch.Generator().manual_seed(5)
    )
    moved = dict(batch, **{keys.HAND_OBJECT_CLOUD_VISION: other})  # another shape (the encoder is scale-free)
    assert not torch.allclose(policy.encode_frames({k: moved[k] for k in reads}).tokens, base)


REGRESSION_ARM = [n for n in NAMES if getattr(policy_config(n, "tiny"), "differentiated", False)]


@pytest.mark.parametrize("name", REGRESSION_ARM)
def test_the_arm_head_stays_in_the_demonstrations_range(name):
    """The MLP arm head is held to the normalised range, as the diffusion heads' x_0 is: pushed far out
    (as it extrapolates off the training states), its targets stop at the edge of the recorded ones."""
    policy, batch = tiny_policy(name)
    with torch.no_grad():
        policy.arm_head.net[-1].bias.fill_(50.0)  # 50 half-ranges above the top of every channel
    arm = policy.predict_action(batch, torch.Generator().manual_seed(5)).arm_action
    top = batch["arm_action"].amax(dim=(0, 1))
    torch.testing.assert_close(arm, top.expand_as(arm))
