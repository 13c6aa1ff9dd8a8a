"""The privileged-state policy: robot state + the task object's pose and shape -> DP3's diffusion head, no camera,
no touch.

A rung of the diagnostic ladder (docs/results.md), not a method of the paper: it sees what the scripted experts
plan from (the object's pose at the start and its shape, ``transdex/sim/privileged.py``; simulated data only)
and is trained by
the same loop with the same windows and head as DP3. If it succeeds where the point-cloud policies fail, control
learning works and perception is what breaks; if it fails too, the data, the schedule or the action interface do.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import nn

from transdex import keys
from transdex.models.blocks import mlp
from transdex.models.dp3 import CPU_DOWN_DIMS, TINY_SIZES, DP3Config, DP3Policy
from transdex.models.normalizer import Mode
from transdex.sim.privileged import OBJECT_POSE_DIM, OBJECT_SHAPE_DIM


@dataclass(frozen=True)
class PrivilegedConfig(DP3Config):
    object_dims: tuple[int, ...] = (64, 64)  # MLP widths of the object's feature (as DP3's state MLP)

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """s, the object pose and shape (derived from the episode's metadata: ``policy_dataset.DERIVED``)."""
        return tuple(sorted((keys.OBJECT_POSE, keys.OBJECT_SHAPE, keys.STATE)))


def cpu() -> PrivilegedConfig:
    """DP3's ``cpu`` sizes."""
    return PrivilegedConfig(down_dims=CPU_DOWN_DIMS)


def tiny() -> PrivilegedConfig:
    return PrivilegedConfig(**TINY_SIZES, object_dims=(16, 16))


class PrivilegedPolicy(DP3Policy):
    """DP3Policy whose per-frame encoder reads the normalised object pose and shape (B*T, 4 + 4) instead of a
    cloud."""

    def build_point_encoder(self, fields: dict[str, tuple[int, Mode]]) -> nn.Module:
        fields[keys.OBJECT_POSE] = (OBJECT_POSE_DIM, "min_max")
        fields[keys.OBJECT_SHAPE] = (OBJECT_SHAPE_DIM, "min_max")
        return nn.Sequential(mlp((OBJECT_POSE_DIM + OBJECT_SHAPE_DIM, *self.config.object_dims)), nn.ReLU())

    def frame_feature_dim(self) -> int:
        return self.config.object_dims[-1]

    def encode_points(self, flat: Mapping[str, torch.Tensor]) -> torch.Tensor:
        pose, shape = (self.normalizer.normalize(k, flat[k]) for k in (keys.OBJECT_POSE, keys.OBJECT_SHAPE))
        return self.point_encoder(torch.cat([pose, shape], dim=-1))
