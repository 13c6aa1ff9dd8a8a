"""transdex/training/ema.py: diffusion_policy's decay schedule and what is averaged."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from formats.errors import ConfigError
from transdex.training.ema import EMA, EMAConfig


def test_decay_follows_the_power_schedule():
    ema = EMA(nn.Linear(2, 2))
    assert ema.decay(1) == 0.0  # the first update copies the weights
    assert ema.decay(2) == pytest.approx(1 - 2**-0.75)
    assert ema.decay(101) == pytest.approx(1 - 101**-0.75)
    assert ema.decay(10**9) == 0.9999  # capped at max_value
    with pytest.raises(ConfigError, match="ema"):
        EMAConfig(max_value=1.0)


def test_update_averages_trained_parameters_and_copies_the_rest():
    model = nn.Sequential(nn.Linear(3, 2), nn.BatchNorm1d(2))
    model[1].requires_grad_(False)  # stands in for a frozen pre-trained part
    ema = EMA(model)
    history = []
    for step in (1, 2, 3):
        with torch.no_grad():
            for p in model.parameters():
                p.add_(1.0)
            model[1].running_mean.add_(1.0)
        ema.update(model, step)
        history.append(model[0].weight.detach().clone())
    expected = history[0]
    for step, weight in zip((2, 3), history[1:]):
        expected = ema.decay(step) * expected + (1 - ema.decay(step)) * weight
    torch.testing.assert_close(ema.averaged[0].weight, expected)
    torch.testing.assert_close(ema.averaged[1].weight, model[1].weight)  # frozen: copied
    torch.testing.assert_close(ema.averaged[1].running_mean, model[1].running_mean)  # buffers: copied
    assert not any(p.requires_grad for p in ema.averaged.parameters())
