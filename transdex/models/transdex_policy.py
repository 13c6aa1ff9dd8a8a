"""The TransDex visuo-tactile fusion policy: encoders -> M fusion rounds -> arm head P_a -> hand head P_h.

Paper, Method, "Visuo-Tactile Fusion Motor Policy", in its order. Per observed frame: the global cloud
P_g -> F_g, the hand-object cloud P_ho -> pre-trained encoder's F_[cls] -> MLP -> F_[cls]', the tactile
points P_ho^t -> F_pos_t, the force image I_f -> F_t (one token per force axis). Over the obs_T window:
F_s^(0) = [F_g, F_[cls]', F_pos_t], F_c^(0) = [F_t]; each round F_s = SelfAttn(F_s), F_c = CrossAttn(F_c, F_s).
P_a is an MLP on pooled F_s^(M) + state; P_h a conditional diffusion model (1-D UNet) on pooled F_c^(M) + state.
Loss L_t = l1 MSE(arm) + l2 diffusion MSE.

Encoding is per frame and independent of the frame's place in the window (time embeddings are added in
the fusion), so a robot loop encodes each new frame once and re-runs only fusion and heads
(``transdex.inference.Policy``). The parts shared with the baselines (point-cloud encoder, diffusion head,
outputs) are in ``blocks``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import torch
import torch.nn.functional as F
from torch import nn

from formats.errors import ConfigError
from transdex import keys
from transdex.config import config_differences
from transdex.geometry.grouping import batched_farthest_point_sample, gather_points
from transdex.models import reconstruction
from transdex.models.attention import Block
from transdex.models.blocks import (
    ActionOutput,
    Batch,
    DiffusionHead,
    FrameFeatures,
    LossOutput,
    PointCloudEncoder,
    mlp,
    reset_parameters,
)
from transdex.models.normalizer import Mode, Normalizer
from transdex.models.reconstruction import ReconstructionConfig, ReconstructionEncoder
from transdex.models.scheduler import SchedulerConfig
from transdex.models.unet1d import UNet1DConfig

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TransDexConfig:
    obs_T: int = 3  # authors' setting: observed frames per sample
    pred_T: int = 8  # authors' setting: executed actions per chunk, from the current frame on (= horizon)
    state_dim: int = 22  # s: 6-D end-effector pose + 16 hand joints
    arm_dim: int = 6
    hand_dim: int = 16
    embed_dim: int = 384  # authors' setting: D of every fusion token
    global_encoder_dims: tuple[int, ...] = (
        64,
        128,
        256,
    )  # MLP + LayerNorm widths before the max-pool (DP3's)
    encoder: ReconstructionConfig = field(
        default_factory=reconstruction.paper
    )  # the pre-trained encoder's sizes
    pretrained_encoder: bool = True  # False: transdex_no_pretrain (same encoder, random init, trained)
    freeze_encoder: bool = True  # keep F_[cls] as pre-trained; the learnable MLP after it adapts it
    cls_mlp_dims: tuple[int, ...] = (384,)  # hidden widths of the MLP F_[cls] -> F_[cls]'
    use_tactile: bool = True  # False: transdex_no_tactile
    tactile_encoder_dims: tuple[int, ...] = (64, 128)  # PointNet widths of the tactile points encoder
    force_image_shape: tuple[int, int] = (
        22,
        30,
    )  # rows x columns of I_f (authors: 12 tip + 10 pad rows, 5 x 6 cols)
    force_cnn_channels: tuple[int, ...] = (16, 32)  # 3x3 conv widths of the CNN shared by the three axes
    force_pool: int = 3  # authors: adaptive pool to 3 x 3
    num_query_tokens: int = 3  # no-tactile only: learned F_c^(0) tokens per frame (as many as force axes)
    fusion_rounds: int = 6  # M, authors' setting
    num_heads: int = 6  # authors' setting
    ffn_dim: int = 512  # authors' setting
    differentiated: bool = True  # False: transdex_no_diff_pred (one diffusion head over all 22 dims)
    arm_hidden_dims: tuple[int, ...] = (256, 256)  # authors' setting
    hand_down_dims: tuple[int, ...] = (256, 512, 1024)  # authors' setting
    step_embed_dim: int = 256  # authors' setting
    unet_kernel_size: int = 5
    unet_num_groups: int = 8
    scheduler: SchedulerConfig = field(default_factory=SchedulerConfig)
    arm_loss_weight: float = 0.6  # lambda_1, authors' setting
    hand_loss_weight: float = 0.4  # lambda_2, authors' setting

    def __post_init__(self) -> None:
        if self.embed_dim % self.num_heads:
            raise ConfigError("embed_dim", f"{self.embed_dim} not divisible by num_heads={self.num_heads}")
        if self.obs_T < 1 or self.pred_T < 1:
            raise ConfigError("obs_T", f"obs_T {self.obs_T} and pred_T {self.pred_T}, expected >= 1")
        multiple = 2 ** (len(self.hand_down_dims) - 1)
        if self.pred_T % multiple:
            raise ConfigError(
                "pred_T", f"{self.pred_T}, expected a multiple of {multiple} (hand_down_dims levels)"
            )
        if not self.pretrained_encoder and self.freeze_encoder:
            raise ConfigError(
                "freeze_encoder", "True with pretrained_encoder False, expected a trained random encoder"
            )
        if self.arm_dim + self.hand_dim != self.state_dim:
            raise ConfigError(
                "state_dim", f"{self.state_dim}, expected arm_dim + hand_dim = {self.arm_dim + self.hand_dim}"
            )

    @property
    def horizon(self) -> int:
        """Frames of action targets per sample: TransDex predicts exactly the pred_T actions it executes."""
        return self.pred_T

    @property
    def action_offset(self) -> int:
        """Index in the target window of the first executed action."""
        return 0

    @property
    def hand_object_key(self) -> str:
        """P_ho, or without tactile P_ho^v (the crop alone): the no-tactile ablation must not see the taxels."""
        return keys.HAND_OBJECT_CLOUD if self.use_tactile else keys.HAND_OBJECT_CLOUD_VISION

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """P_g, P_ho (or P_ho^v) and s, with touch also the tactile points, their mask and I_f."""
        tactile = (
            (keys.TACTILE_POINTS, keys.TACTILE_POINTS_MASK, keys.FORCE_IMAGE) if self.use_tactile else ()
        )
        return tuple(sorted((keys.GLOBAL_CLOUD_ZARR, self.hand_object_key, keys.STATE, *tactile)))


def paper() -> TransDexConfig:
    """The authors' sizes (docs/sources.md): 384-d tokens, 6 rounds, hand UNet [256, 512, 1024], 100 / 10 DDIM steps."""
    return TransDexConfig()


def fast() -> TransDexConfig:
    """A faster preset for 2 CPU cores (target >= 25 Hz per chunk, benchmarks/policy_latency.py).

    The pre-training encoder's ``cpu`` preset (192-d, 4 blocks), 256-d fusion tokens, 3 rounds, a [128, 256]
    hand UNet (2.3 M parameters, cache-resident) instead of [256, 512, 1024] (72 M, memory-bound at batch 1),
    and 5 DDIM steps instead of 10 (still trained on the 100-step schedule).
    """
    return TransDexConfig(
        encoder=reconstruction.cpu(),
        embed_dim=256,
        num_heads=4,
        cls_mlp_dims=(256,),
        fusion_rounds=3,
        ffn_dim=512,
        hand_down_dims=(128, 256),
        step_embed_dim=128,
        scheduler=SchedulerConfig(num_inference_steps=5),
    )


def cpu() -> TransDexConfig:
    """Trains on one task in well under an hour on 2 CPU cores (``transdex train policy --preset cpu``).

    ``fast``'s pre-trained encoder (192-d, 4 blocks) with a smaller fusion (128-d tokens, 2 rounds), DP3's
    two observed frames instead of the authors' three (encoding is most of a training step), and the
    full 10-step DDIM sampling: a training step of 32 windows costs about 1 s on one core (docs/training.md).
    """
    return TransDexConfig(
        obs_T=2,
        encoder=reconstruction.cpu(),
        embed_dim=128,
        num_heads=4,
        cls_mlp_dims=(128,),
        fusion_rounds=2,
        ffn_dim=256,
        arm_hidden_dims=(256, 256),
        hand_down_dims=(128, 256),
        step_embed_dim=64,
    )


def tiny() -> TransDexConfig:
    """A few-hundred-thousand-parameter model for tests."""
    encoder = ReconstructionConfig(
        num_points=64, num_groups=8, group_size=8, embed_dim=32, depth=1, num_heads=2, pre_encoder_width=32
    )
    return TransDexConfig(
        obs_T=2,
        pred_T=4,
        embed_dim=32,
        num_heads=2,
        ffn_dim=64,
        fusion_rounds=2,
        global_encoder_dims=(16, 32),
        encoder=encoder,
        cls_mlp_dims=(32,),
        tactile_encoder_dims=(16, 32),
        force_cnn_channels=(4, 8),
        arm_hidden_dims=(64, 64),
        hand_down_dims=(32, 64),
        step_embed_dim=32,
        unet_num_groups=4,
        scheduler=SchedulerConfig(num_train_timesteps=20, num_inference_steps=4),
    )


# ------------------------------------------------------------------------------------------ encoders


class HandObjectEncoder(nn.Module):
    """P_ho (B, n, 3) -> pre-trained encoder's F_[cls] (B, D_enc) -> learnable MLP -> F_[cls]' (B, D)."""

    def __init__(self, config: TransDexConfig):
        super().__init__()
        self.frozen = config.freeze_encoder
        self.encoder = ReconstructionEncoder(config.encoder)
        self.encoder.requires_grad_(not self.frozen)
        self.adapter = mlp((config.encoder.embed_dim, *config.cls_mlp_dims, config.embed_dim))

    def train(self, mode: bool = True) -> HandObjectEncoder:
        super().train(mode)
        if self.frozen:
            self.encoder.eval()  # a frozen encoder stays in its inference behaviour
        return self

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.adapter(self.cls(points))

    def cls(self, points: torch.Tensor) -> torch.Tensor:
        """P_ho (B, n, 3) -> F_[cls] (B, D_enc), the encoder's output before the learnable MLP."""
        # The encoder sees as many points as it was pre-trained on (FPS, as the corpus loader samples), so its
        # patches cover as much of the object as in pre-training: a 64-point encoder fed 1024 points would
        # see patches 16x smaller.
        count = self.encoder.config.num_points
        if points.shape[1] < count:
            raise ValueError(
                f"hand-object cloud of {points.shape[1]} points, expected at least the pre-trained "
                f"encoder's num_points {count}"
            )
        if points.shape[1] > count:
            points = gather_points(points, batched_farthest_point_sample(points, count))
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
            return self.encoder.encode(points).cls


class ForceImageEncoder(nn.Module):
    """I_f (B, H, W, 3) -> F_t (B, 3, D): one CNN shared across Fx, Fy, Fz, each axis a 1-channel image."""

    def __init__(self, config: TransDexConfig):
        super().__init__()
        layers: list[nn.Module] = []
        for a, b in zip((1, *config.force_cnn_channels[:-1]), config.force_cnn_channels):
            layers.extend([nn.Conv2d(a, b, 3, padding=1), nn.ReLU()])
        self.cnn = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(config.force_pool))
        self.projection = nn.Linear(config.force_cnn_channels[-1] * config.force_pool**2, config.embed_dim)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        B, H, W, A = image.shape
        axes = image.permute(0, 3, 1, 2).reshape(B * A, 1, H, W)  # (B*3, 1, H, W): one image per axis
        h = self.cnn(axes).flatten(1)  # (B*3, C * pool^2)
        return self.projection(h).reshape(B, A, -1)  # (B, 3, D)


# ------------------------------------------------------------------------------------------ fusion


class Fusion(nn.Module):
    """M rounds of F_s^(m) = SelfAttn(F_s^(m-1)), F_c^(m) = CrossAttn(F_c^(m-1), F_s^(m))."""

    def __init__(self, config: TransDexConfig, num_s: int, num_c: int):
        super().__init__()
        D = config.embed_dim
        self.num_s = num_s
        self.time_embedding = nn.Parameter(torch.zeros(config.obs_T, 1, D))  # which frame of the window
        self.modality_embedding = nn.Parameter(torch.zeros(num_s + num_c, D))  # which token of a frame
        self.self_blocks = nn.ModuleList(
            [Block(D, config.num_heads, config.ffn_dim) for _ in range(config.fusion_rounds)]
        )
        self.cross_blocks = nn.ModuleList(
            [Block(D, config.num_heads, config.ffn_dim, cross=True) for _ in range(config.fusion_rounds)]
        )
        self.norm_s = nn.LayerNorm(D)
        self.norm_c = nn.LayerNorm(D)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, obs_T, K_s + K_c, D) per-frame tokens -> F_s^(M) (B, obs_T K_s, D), F_c^(M) (B, obs_T K_c, D)."""
        B, T, K, D = tokens.shape
        x = tokens + self.time_embedding[:T] + self.modality_embedding  # (B, obs_T, K, D)
        f_s = x[:, :, : self.num_s].reshape(B, T * self.num_s, D)  # F_s^(0)
        f_c = x[:, :, self.num_s :].reshape(B, T * (K - self.num_s), D)  # F_c^(0)
        for self_block, cross_block in zip(self.self_blocks, self.cross_blocks):
            f_s = self_block(f_s)
            f_c = cross_block(f_c, f_s)
        return self.norm_s(f_s), self.norm_c(f_c)


# ------------------------------------------------------------------------------------------ heads


class ArmHead(nn.Module):
    """P_a: MLP on [pooled F_s^(M), flattened state] -> a_a (B, horizon, 6)."""

    def __init__(self, cond_dim: int, hidden: tuple[int, ...], horizon: int, arm_dim: int):
        super().__init__()
        self.shape = (horizon, arm_dim)
        self.net = mlp((cond_dim, *hidden, horizon * arm_dim))

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        return self.net(cond).reshape(-1, *self.shape)  # (B, horizon, 6)


# ------------------------------------------------------------------------------------------ policy


class TransDexPolicy(nn.Module):
    def __init__(self, config: TransDexConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.config = config
        D = config.embed_dim
        self.global_encoder = PointCloudEncoder(6, config.global_encoder_dims, D)  # xyz + rgb
        self.hand_object_encoder = HandObjectEncoder(config)
        fields: dict[str, tuple[int, Mode]] = {keys.STATE: (config.state_dim, "min_max")}
        if config.use_tactile:
            self.tactile_encoder = PointCloudEncoder(3, config.tactile_encoder_dims, D)
            self.force_encoder = ForceImageEncoder(config)
            fields[keys.FORCE_IMAGE] = (3, "min_max")
            num_s, num_c = 3, 3  # [F_g, F_cls', F_pos_t], [F_t^x, F_t^y, F_t^z]
        else:
            # Without touch F_c^(0) is a learned query set that reads F_s: the two heads keep their own features.
            self.query_tokens = nn.Parameter(torch.zeros(config.num_query_tokens, D))
            num_s, num_c = 2, config.num_query_tokens
        self.fusion = Fusion(config, num_s, num_c)
        state_cond = config.obs_T * config.state_dim
        unet = UNet1DConfig(
            input_dim=config.hand_dim,
            cond_dim=D + state_cond,
            down_dims=config.hand_down_dims,
            step_embed_dim=config.step_embed_dim,
            kernel_size=config.unet_kernel_size,
            num_groups=config.unet_num_groups,
        )
        if config.differentiated:
            self.arm_head = ArmHead(D + state_cond, config.arm_hidden_dims, config.horizon, config.arm_dim)
            self.hand_head = DiffusionHead(unet, config.scheduler, config.horizon)
            fields[keys.ARM_ACTION] = (config.arm_dim, "min_max")
            fields[keys.HAND_ACTION] = (config.hand_dim, "min_max")
        else:
            whole = replace(unet, input_dim=config.state_dim, cond_dim=2 * D + state_cond)
            self.action_head = DiffusionHead(whole, config.scheduler, config.horizon)
            fields[keys.ACTION] = (config.state_dim, "min_max")
        self.normalizer = Normalizer(fields)
        if generator is not None:
            reset_parameters(self, generator)
        logger.info("TransDex policy: %.2f M parameters", sum(p.numel() for p in self.parameters()) / 1e6)

    def set_normalizer(self, stats: Mapping[str, Mapping[str, object]]) -> None:
        """Fit the normalizer from dataset statistics {key: {min, max, mean, std, ...}}."""
        self.normalizer.fit(stats)

    def load_pretrained_encoder(self, path: str) -> None:
        """Load the pre-training's ``encoder.pt`` into the hand-object encoder; its config must match."""
        encoder = ReconstructionEncoder.load(path, device=self.normalizer.fields[keys.STATE].min.device)
        if encoder.config != self.config.encoder:
            raise ConfigError(
                "encoder",
                f"{path}: {config_differences(encoder.config, self.config.encoder)} (build the "
                "policy from the file's architecture: PolicyTrainConfig.network_config)",
            )
        self.hand_object_encoder.encoder.load_state_dict(encoder.state_dict())

    def frozen_features(self) -> dict[str, str]:
        """{observation key: feature key} for inputs whose encoder is frozen: a trainer computes their feature
        once per dataset frame (``encode_frozen``) and passes it under the feature key instead."""
        return {self.config.hand_object_key: keys.HAND_OBJECT_CLS} if self.config.freeze_encoder else {}

    @torch.no_grad()
    def encode_frozen(self, key: str, values: torch.Tensor) -> torch.Tensor:
        """Frames (N, ...) of a ``frozen_features`` key -> their features (N, F)."""
        if key not in self.frozen_features():
            raise KeyError(f"{key} has no frozen encoder")
        return self.hand_object_encoder.cls(values)

    def encode_frames(self, obs: Batch) -> FrameFeatures:
        """Observations with a time axis (B, T, ...) -> per-frame tokens (B, T, K, D); frames are independent.
        F_[cls] is read from ``hand_object_cls`` when the batch holds it (``frozen_features``)."""
        state = obs[keys.STATE]
        B, T = state.shape[:2]
        flat = {key: value.flatten(0, 1) for key, value in obs.items()}  # (B*T, ...)
        encoder = self.hand_object_encoder
        hand_object = (
            encoder.adapter(flat[keys.HAND_OBJECT_CLS])
            if keys.HAND_OBJECT_CLS in flat
            else encoder(flat[self.config.hand_object_key])
        )  # F_[cls]' (B*T, D)
        parts = [self.global_encoder(flat[keys.GLOBAL_CLOUD_ZARR]), hand_object]  # F_g, F_[cls]' (B*T, D)
        if self.config.use_tactile:
            parts.append(
                self.tactile_encoder(flat[keys.TACTILE_POINTS], flat[keys.TACTILE_POINTS_MASK])
            )  # F_pos_t
            force = self.normalizer.normalize(keys.FORCE_IMAGE, flat[keys.FORCE_IMAGE])
            tokens = torch.cat([torch.stack(parts, dim=1), self.force_encoder(force)], dim=1)  # (B*T, 6, D)
        else:
            tokens = torch.cat([torch.stack(parts, dim=1), self.query_tokens.expand(B * T, -1, -1)], dim=1)
        return FrameFeatures(
            tokens=tokens.reshape(B, T, *tokens.shape[1:]),  # (B, T, K, D)
            state=self.normalizer.normalize(keys.STATE, state),
        )

    def conditions(self, features: FrameFeatures) -> tuple[torch.Tensor, torch.Tensor]:
        """Fusion, then the heads' conditions: [mean F_s^(M), s] (B, D + obs_T 22) and [mean F_c^(M), s]."""
        if features.tokens.shape[1] != self.config.obs_T:
            raise ValueError(
                f"window of {features.tokens.shape[1]} frames, expected obs_T {self.config.obs_T}"
            )
        f_s, f_c = self.fusion(features.tokens)
        state = features.state.flatten(1)  # (B, obs_T * 22)
        return torch.cat([f_s.mean(dim=1), state], dim=-1), torch.cat([f_c.mean(dim=1), state], dim=-1)

    def compute_loss(self, batch: Batch, generator: torch.Generator | None = None) -> LossOutput:
        """L_t for a batch of windows: observations (B, obs_T, ...) and targets (B, horizon, ...)."""
        arm_cond, hand_cond = self.conditions(self.encode_frames(batch))
        if not self.config.differentiated:
            action = self.normalizer.normalize(keys.ACTION, batch[keys.ACTION])
            cond = torch.cat([arm_cond, hand_cond[:, : self.config.embed_dim]], dim=-1)  # [F_s, s, F_c]
            loss = self.action_head.loss(action, cond, generator)
            return LossOutput(loss=loss, arm_loss=torch.zeros_like(loss), hand_loss=loss)
        arm = self.normalizer.normalize(keys.ARM_ACTION, batch[keys.ARM_ACTION])
        hand = self.normalizer.normalize(keys.HAND_ACTION, batch[keys.HAND_ACTION])
        arm_loss = F.mse_loss(self.arm_head(arm_cond), arm)
        hand_loss = self.hand_head.loss(hand, hand_cond, generator)
        loss = self.config.arm_loss_weight * arm_loss + self.config.hand_loss_weight * hand_loss
        return LossOutput(loss=loss, arm_loss=arm_loss, hand_loss=hand_loss)

    forward = compute_loss

    def predict_from_features(
        self, features: FrameFeatures, generator: torch.Generator | None = None
    ) -> ActionOutput:
        """Fusion and heads over an encoded window (B, obs_T, K, D) -> actions in dataset units."""
        arm_cond, hand_cond = self.conditions(features)
        if not self.config.differentiated:
            cond = torch.cat([arm_cond, hand_cond[:, : self.config.embed_dim]], dim=-1)
            action = self.normalizer.unnormalize(keys.ACTION, self.action_head.sample(cond, generator))
            arm, hand = action.split([self.config.arm_dim, self.config.hand_dim], dim=-1)
            return ActionOutput(arm_action=arm, hand_action=hand, action=action)
        arm = self.arm_head(arm_cond)
        if self.config.scheduler.clip_sample:
            # Held to the demonstrations' range as the diffusion heads' x_0 is: the MLP extrapolates once the
            # observation leaves the training states (targets metres off the table, docs/results.md, stop 31).
            arm = arm.clamp(-self.config.scheduler.clip_sample_range, self.config.scheduler.clip_sample_range)
        arm = self.normalizer.unnormalize(keys.ARM_ACTION, arm)
        hand = self.normalizer.unnormalize(keys.HAND_ACTION, self.hand_head.sample(hand_cond, generator))
        return ActionOutput(arm_action=arm, hand_action=hand, action=torch.cat([arm, hand], dim=-1))

    def predict_action(self, obs: Batch, generator: torch.Generator | None = None) -> ActionOutput:
        """Actions (B, pred_T, ...) for observation windows (B, obs_T, ...)."""
        return self.predict_from_features(self.encode_frames(obs), generator)
