"""Per-dimension normalisation of observations and actions, with its statistics kept in the state_dict.

Each key normalises its last axis channel by channel: ``min_max`` maps [min, max] to [-1, 1] (the authors'
choice for actions and state), ``mean_std`` maps to zero mean and unit std, ``identity`` passes through.
``normalize`` and ``unnormalize`` are one affine map and its inverse (x * scale + offset). The dataset
statistics are buffers, so a checkpoint carries them and a policy never meets data scaled otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from transdex import keys

Mode = Literal["min_max", "mean_std", "identity"]
STATISTICS = ("min", "max", "mean", "std")
RANGE_EPS = 1e-4  # a channel whose range (or std) is below this is constant: it is centred, not scaled


class FieldNormalizer(nn.Module):
    """Normalisation of one key, (..., C) -> (..., C); statistics are (C,) float32 buffers."""

    def __init__(self, num_channels: int, mode: Mode):
        super().__init__()
        if mode not in ("min_max", "mean_std", "identity"):
            raise ValueError(f"normalizer mode {mode!r}, expected 'min_max', 'mean_std' or 'identity'")
        self.mode = mode
        for name, value in (("min", -1.0), ("max", 1.0), ("mean", 0.0), ("std", 1.0)):
            self.register_buffer(name, torch.full((num_channels,), value))
        self.register_buffer("fitted", torch.tensor(False))

    def fit(self, stats: Mapping[str, npt.ArrayLike]) -> None:
        """Copy min / max / mean / std (each (C,)) from dataset statistics; other entries are ignored."""
        for name in STATISTICS:
            value = torch.as_tensor(np.asarray(stats[name], dtype=np.float64), dtype=torch.float32)
            buffer = getattr(self, name)
            if value.shape != buffer.shape:
                raise ValueError(
                    f"statistic {name!r} of shape {tuple(value.shape)}, expected {tuple(buffer.shape)}"
                )
            buffer.copy_(value)
        self.fitted.fill_(True)

    def affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(scale, offset), each (C,): normalised = x * scale + offset."""
        if self.mode == "identity":
            return torch.ones_like(self.min), torch.zeros_like(self.min)
        if self.mode == "min_max":
            spread, centre = self.max - self.min, (self.max + self.min) / 2
            half = torch.where(spread < RANGE_EPS, torch.ones_like(spread), spread / 2)
        else:
            centre = self.mean
            half = torch.where(self.std < RANGE_EPS, torch.ones_like(self.std), self.std)
        scale = 1.0 / half
        return scale, -centre * scale

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        scale, offset = self.affine()
        return x * scale + offset

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        scale, offset = self.affine()
        return (y - offset) / scale


class Normalizer(nn.Module):
    """A FieldNormalizer per key, declared up front (so a state_dict loads before any fit)."""

    def __init__(self, fields: Mapping[str, tuple[int, Mode]]):
        super().__init__()
        self.fields = nn.ModuleDict(
            {key: FieldNormalizer(c, mode) for key, (c, mode) in sorted(fields.items())}
        )

    def fit(self, stats: Mapping[str, Mapping[str, npt.ArrayLike]]) -> None:
        """Fit every declared key from dataset statistics {key: {min, max, mean, std, ...}}.

        ``arm_action`` and ``hand_action`` may instead be cut from ``action``'s first 6 and last 16 channels,
        as the dataset stores the concatenated action.
        """
        for key, field in self.fields.items():
            if key in stats:
                field.fit(stats[key])
            elif key in _ACTION_SLICES and keys.ACTION in stats:
                part = _ACTION_SLICES[key]
                field.fit({name: np.asarray(stats[keys.ACTION][name])[part] for name in STATISTICS})
            else:
                raise KeyError(f"normalizer statistics: no entry for {key!r}, have {sorted(stats)}")

    @property
    def fitted(self) -> bool:
        return all(bool(field.fitted) for field in self.fields.values())

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return self.fields[key].normalize(x)

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:
        return self.fields[key].unnormalize(y)


ARM_DIM, HAND_DIM = 6, 16  # end-effector pose (position + rotation vector), hand joints
_ACTION_SLICES = {keys.ARM_ACTION: slice(0, ARM_DIM), keys.HAND_ACTION: slice(ARM_DIM, ARM_DIM + HAND_DIM)}
