"""An exponential moving average of a model's weights, the copy a policy run evaluates and exports.

diffusion_policy's and DP3's ``EMAModel``: the decay at optimisation step k is
``1 - (1 + k / inv_gamma) ** -power``, clipped to [min_value, max_value] (their setting: power 0.75, max
0.9999), so early steps follow the weights closely and late ones average over thousands of steps. Buffers
(the normalizer's statistics) and frozen parameters (a frozen pre-trained encoder) are copied, not averaged.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import nn

from formats.errors import ConfigError


@dataclass(frozen=True)
class EMAConfig:
    """The decay schedule (diffusion_policy's defaults)."""

    power: float = 0.75
    inv_gamma: float = 1.0
    min_value: float = 0.0
    max_value: float = 0.9999

    def __post_init__(self) -> None:
        if self.power <= 0 or self.inv_gamma <= 0:
            raise ConfigError("ema", f"power {self.power}, inv_gamma {self.inv_gamma}, expected > 0")
        if not 0 <= self.min_value <= self.max_value < 1:
            raise ConfigError(
                "ema", f"min_value {self.min_value}, max_value {self.max_value}, expected 0 <= min <= max < 1"
            )


class EMA:
    """The averaged copy of ``model``, updated after every optimiser step."""

    def __init__(self, model: nn.Module, config: EMAConfig = EMAConfig()):
        self.config = config
        self.averaged = copy.deepcopy(model).eval().requires_grad_(False)

    def decay(self, step: int) -> float:
        """The weight of the old average after optimisation step ``step`` (1-based); 0 at the first."""
        c = self.config
        k = step - 1
        if k <= 0:
            return 0.0
        return min(max(1.0 - (1.0 + k / c.inv_gamma) ** -c.power, c.min_value), c.max_value)

    @torch.no_grad()
    def update(self, model: nn.Module, step: int) -> None:
        decay = self.decay(step)
        for averaged, current in zip(self.averaged.parameters(), model.parameters(), strict=True):
            if current.requires_grad:
                averaged.mul_(decay).add_(current.detach(), alpha=1.0 - decay)
            else:
                averaged.copy_(current)
        for averaged, current in zip(self.averaged.buffers(), model.buffers(), strict=True):
            averaged.copy_(current)
