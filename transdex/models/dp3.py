"""The DP3 baseline (Ze et al. 2024): compact point encoder + state MLP -> one diffusion head over the whole action.

DP3's published design: the cloud's xyz only (no colour, no touch) through an MLP 3 -> 64 -> 128 -> 256 with
LayerNorm, a max-pool and a projection to 64; the state through an MLP to 64; the per-frame [64 + 64] features of
the n_obs = 2 observed frames flattened into the condition of a 1-D conditional UNet that denoises the whole
horizon (16 steps) of 22-D actions, of which 8 from the current frame on are executed.
``vitac3d`` and ``tacdex3d`` reuse this body and change only the per-frame encoder.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import nn

from formats.errors import ConfigError
from transdex import keys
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
from transdex.models.scheduler import SchedulerConfig
from transdex.models.unet1d import UNet1DConfig

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DP3Config:
    obs_T: int = 2  # DP3: n_obs_steps 2
    horizon: int = 16  # DP3: horizon 16, the denoised chunk, from the first observed frame on
    pred_T: int = 8  # DP3: n_action_steps 8, executed from the current frame on
    state_dim: int = 22
    arm_dim: int = 6
    hand_dim: int = 16
    point_channels: int = 3  # DP3: xyz only
    encoder_dims: tuple[int, ...] = (64, 128, 256)  # DP3's point MLP
    point_feature_dim: int = 64  # DP3's projection
    state_mlp_dims: tuple[int, ...] = (64, 64)  # DP3's state MLP
    down_dims: tuple[int, ...] = (512, 1024, 2048)  # DP3's UNet
    step_embed_dim: int = 128  # DP3's setting
    unet_kernel_size: int = 5
    unet_num_groups: int = 8
    scheduler: SchedulerConfig = field(
        default_factory=SchedulerConfig
    )  # DP3: DDIM 100 / 10, cos, clip, sample

    def __post_init__(self) -> None:
        if self.obs_T - 1 + self.pred_T > self.horizon:
            raise ConfigError(
                "pred_T",
                f"{self.pred_T} with obs_T {self.obs_T}, expected obs_T - 1 + pred_T <= horizon {self.horizon}",
            )
        multiple = 2 ** (len(self.down_dims) - 1)
        if self.horizon % multiple:
            raise ConfigError(
                "horizon", f"{self.horizon}, expected a multiple of {multiple} (down_dims levels)"
            )

    @property
    def action_offset(self) -> int:
        """Index in the target window of the first executed action (the current frame)."""
        return self.obs_T - 1

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The global cloud (its xyz) and s."""
        return tuple(sorted((keys.GLOBAL_CLOUD_ZARR, keys.STATE)))


def paper() -> DP3Config:
    """DP3's published sizes."""
    return DP3Config()


# The UNet of every DP3-bodied policy's ``cpu`` preset: 4.6 M parameters, not 255 M.
CPU_DOWN_DIMS = (64, 128, 256)
# The sizes every DP3-bodied policy's ``tiny`` (test) preset shares; each adds its own encoder's.
TINY_SIZES = dict(
    obs_T=2,
    horizon=8,
    pred_T=4,
    state_mlp_dims=(16, 16),
    down_dims=(32, 64),
    step_embed_dim=32,
    unet_num_groups=4,
    scheduler=SchedulerConfig(num_train_timesteps=20, num_inference_steps=4),
)


def cpu() -> DP3Config:
    """DP3's encoder, windows and schedule with the ``CPU_DOWN_DIMS`` UNet: it trains on one task in well under
    an hour on 2 CPU cores, as TransDex's ``cpu`` preset does."""
    return DP3Config(down_dims=CPU_DOWN_DIMS)


def tiny() -> DP3Config:
    return DP3Config(**TINY_SIZES, encoder_dims=(16, 32), point_feature_dim=16)


class DP3Policy(nn.Module):
    """Per-frame [point feature, state feature] -> flattened over obs_T -> UNet diffusion over (horizon, 22)."""

    def __init__(self, config: DP3Config, generator: torch.Generator | None = None):
        super().__init__()
        self.config = config
        fields: dict[str, tuple[int, Mode]] = {
            keys.STATE: (config.state_dim, "min_max"),
            keys.ACTION: (config.state_dim, "min_max"),
        }
        self.point_encoder = self.build_point_encoder(fields)
        self.state_encoder = nn.Sequential(mlp((config.state_dim, *config.state_mlp_dims)), nn.ReLU())
        frame_dim = self.frame_feature_dim() + config.state_mlp_dims[-1]
        unet = UNet1DConfig(
            input_dim=config.state_dim,
            cond_dim=config.obs_T * frame_dim,
            down_dims=config.down_dims,
            step_embed_dim=config.step_embed_dim,
            kernel_size=config.unet_kernel_size,
            num_groups=config.unet_num_groups,
        )
        self.action_head = DiffusionHead(unet, config.scheduler, config.horizon)
        self.normalizer = Normalizer(fields)
        if generator is not None:
            reset_parameters(self, generator)
        logger.info(
            "%s: %.2f M parameters", type(self).__name__, sum(p.numel() for p in self.parameters()) / 1e6
        )

    # The per-frame visual (and tactile) encoder: the one part the 3D-ViTac and 3DTacDex-P variants change.
    def build_point_encoder(self, fields: dict[str, tuple[int, Mode]]) -> nn.Module:
        return PointCloudEncoder(
            self.config.point_channels, self.config.encoder_dims, self.config.point_feature_dim
        )

    def frame_feature_dim(self) -> int:
        return self.config.point_feature_dim

    def encode_points(self, flat: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """(B*T, p, 6) global cloud -> (B*T, 64) from its xyz."""
        return self.point_encoder(flat[keys.GLOBAL_CLOUD_ZARR][..., : self.config.point_channels])

    def set_normalizer(self, stats: Mapping[str, Mapping[str, object]]) -> None:
        self.normalizer.fit(stats)

    def frozen_features(self) -> dict[str, str]:
        """No input has a frozen encoder (TransDexPolicy.frozen_features)."""
        return {}

    def encode_frozen(self, key: str, values: torch.Tensor) -> torch.Tensor:
        raise KeyError(f"{key} has no frozen encoder")

    def encode_frames(self, obs: Batch) -> FrameFeatures:
        """Observations (B, T, ...) -> per-frame features (B, T, 1, F) and normalised state (B, T, 22)."""
        state = self.normalizer.normalize(keys.STATE, obs[keys.STATE])
        B, T = state.shape[:2]
        flat = {key: value.flatten(0, 1) for key, value in obs.items()}  # (B*T, ...)
        feature = torch.cat(
            [self.encode_points(flat), self.state_encoder(state.flatten(0, 1))], dim=-1
        )  # (B*T, F)
        return FrameFeatures(tokens=feature.reshape(B, T, 1, -1), state=state)

    def condition(self, features: FrameFeatures) -> torch.Tensor:
        if features.tokens.shape[1] != self.config.obs_T:
            raise ValueError(
                f"window of {features.tokens.shape[1]} frames, expected obs_T {self.config.obs_T}"
            )
        return features.tokens.flatten(1)  # (B, obs_T * F)

    def compute_loss(self, batch: Batch, generator: torch.Generator | None = None) -> LossOutput:
        """Diffusion MSE over the whole (B, horizon, 22) action window."""
        action = self.normalizer.normalize(keys.ACTION, batch[keys.ACTION])
        loss = self.action_head.loss(action, self.condition(self.encode_frames(batch)), generator)
        return LossOutput(loss=loss, arm_loss=torch.zeros_like(loss), hand_loss=loss)

    forward = compute_loss

    def predict_from_features(
        self, features: FrameFeatures, generator: torch.Generator | None = None
    ) -> ActionOutput:
        """Denoise the horizon, keep the pred_T actions from the current frame on, in dataset units."""
        window = self.normalizer.unnormalize(
            keys.ACTION, self.action_head.sample(self.condition(features), generator)
        )
        offset = self.config.action_offset
        action = window[:, offset : offset + self.config.pred_T]  # (B, pred_T, 22)
        arm, hand = action.split([self.config.arm_dim, self.config.hand_dim], dim=-1)
        return ActionOutput(arm_action=arm, hand_action=hand, action=action)

    def predict_action(self, obs: Batch, generator: torch.Generator | None = None) -> ActionOutput:
        return self.predict_from_features(self.encode_frames(obs), generator)
