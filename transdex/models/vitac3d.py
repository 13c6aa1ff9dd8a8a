"""The 3D-ViTac-style baseline (Huang et al. 2024): tactile points with their forces joined to the visual cloud.

3D-ViTac puts every tactile point into the visual point cloud and gives each point a feature channel, so one
point encoder sees vision and touch together ("robot synesthesia"). As in the TransDex paper the feature is the
3-D force (the original uses the normal force only). Each point is [xyz, feature, modality flag]: visual points
carry rgb and flag 0, tactile points their normalised force and flag 1; zero-padded tactile points are masked out
of the max-pool. Then DP3's body: a DP3-like encoder + state MLP -> diffusion over the whole action.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch

from transdex import keys
from transdex.models.blocks import PointCloudEncoder
from transdex.models.dp3 import CPU_DOWN_DIMS, TINY_SIZES, DP3Config, DP3Policy
from transdex.models.normalizer import Mode


@dataclass(frozen=True)
class ViTac3DConfig(DP3Config):
    point_channels: int = 7  # xyz + 3 feature channels (rgb or force) + modality flag

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The global cloud, s, and the tactile points with their mask and forces."""
        return tuple(
            sorted(
                (
                    keys.GLOBAL_CLOUD_ZARR,
                    keys.STATE,
                    keys.TACTILE_POINTS,
                    keys.TACTILE_POINTS_MASK,
                    keys.TACTILE_POINT_FORCES,
                )
            )
        )


def paper() -> ViTac3DConfig:
    """DP3's sizes with the 7-channel visuo-tactile cloud."""
    return ViTac3DConfig()


def cpu() -> ViTac3DConfig:
    """DP3's ``cpu`` sizes with the 7-channel visuo-tactile cloud."""
    return ViTac3DConfig(down_dims=CPU_DOWN_DIMS)


def tiny() -> ViTac3DConfig:
    return ViTac3DConfig(**TINY_SIZES, encoder_dims=(16, 32), point_feature_dim=16)


class ViTac3DPolicy(DP3Policy):
    """DP3Policy whose point encoder reads the visuo-tactile cloud (B*T, p + 50, 7)."""

    def build_point_encoder(self, fields: dict[str, tuple[int, Mode]]) -> PointCloudEncoder:
        fields[keys.TACTILE_POINT_FORCES] = (3, "min_max")
        return PointCloudEncoder(
            self.config.point_channels, self.config.encoder_dims, self.config.point_feature_dim
        )

    def encode_points(self, flat: Mapping[str, torch.Tensor]) -> torch.Tensor:
        visual = flat[keys.GLOBAL_CLOUD_ZARR]  # (B*T, p, 6) xyz + rgb
        force = self.normalizer.normalize(
            keys.TACTILE_POINT_FORCES, flat[keys.TACTILE_POINT_FORCES]
        )  # (B*T, 50, 3)
        tactile_mask = flat[keys.TACTILE_POINTS_MASK]  # (B*T, 50)
        zeros, ones = visual[..., :1] * 0, torch.ones_like(force[..., :1])
        cloud = torch.cat(
            [
                torch.cat([visual, zeros], dim=-1),  # [xyz, rgb, 0]
                torch.cat([flat[keys.TACTILE_POINTS], force, ones], dim=-1),
            ],
            dim=1,
        )  # (B*T, p + 50, 7)
        mask = torch.cat([torch.ones_like(visual[..., 0], dtype=torch.bool), tactile_mask], dim=1)
        return self.point_encoder(cloud, mask)
