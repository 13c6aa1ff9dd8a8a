"""Factories for the policy tests: random-but-fixed observation windows and dataset statistics."""

from __future__ import annotations

import numpy as np
import torch

NUM_POINTS = 64  # clouds of the tests: enough for the tiny encoder's 8 groups of 8


def make_batch(batch: int, obs_T: int, horizon: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Every key of the observation/action contract, with small clouds (64 points)."""

    def normal(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=generator)

    B, T = batch, obs_T
    mask = torch.rand(B, T, 50, generator=generator) < 0.3
    return {
        "point_cloud": torch.cat(
            [normal(B, T, NUM_POINTS, 3) * 0.3, torch.rand(B, T, NUM_POINTS, 3, generator=generator)], -1
        ),
        "hand_object_cloud": normal(B, T, NUM_POINTS, 3) * 0.1,
        "tactile_points": normal(B, T, 50, 3) * 0.1 * mask[..., None],
        "tactile_points_mask": mask,
        "tactile_point_forces": normal(B, T, 50, 3) * mask[..., None],
        "tactile_forces": normal(B, T, 660, 3),
        "taxel_positions": normal(B, T, 660, 3) * 0.05,
        "force_image": normal(B, T, 22, 30, 3),
        "state": normal(B, T, 22),
        "arm_action": normal(B, horizon, 6),
        "hand_action": normal(B, horizon, 16),
        "action": normal(B, horizon, 22),
        "hand_object_cloud_vision": normal(B, T, NUM_POINTS, 3) * 0.1,
        "object_pose": normal(B, T, 4),
        "object_shape": normal(B, T, 4),
    }


def stats_of(batch: dict[str, torch.Tensor]) -> dict[str, dict[str, np.ndarray]]:
    """Per-channel {min, max, mean, std} of every float key, as the dataset metadata stores them."""
    out = {}
    for key, value in batch.items():
        if value.dtype == torch.bool:
            continue
        flat = value.reshape(-1, value.shape[-1]).double()
        out[key] = {
            "min": flat.amin(0).numpy(),
            "max": flat.amax(0).numpy(),
            "mean": flat.mean(0).numpy(),
            "std": flat.std(0, unbiased=False).numpy(),
        }
    return out
