"""int8 inference (transdex.models.quantize): close to fp32 layer by layer and policy by policy, reproducible."""

import numpy as np
import pytest
import torch
from test_inference import episode_frames, trained_model
from torch import nn

from formats.errors import ConfigError
from transdex.inference import Policy, load_policy, save_policy
from transdex.models.quantize import Int8Linear, Int8TemporalConv, quantize_int8
from transdex.models.unet1d import TemporalConv


def relative_error(got: torch.Tensor, want: torch.Tensor) -> float:
    got, want = got.detach(), want.detach()
    return float((got - want).abs().max() / want.abs().max())


def test_int8_linear_is_within_two_percent_of_fp32():
    torch.manual_seed(0)
    linear = nn.Linear(64, 32)
    x = torch.randn(5, 7, 64)
    got = Int8Linear(linear)(x)
    assert got.shape == (5, 7, 32)
    assert relative_error(got, linear(x)) < 0.02


@pytest.mark.parametrize("length", [1, 2, 4, 8])
def test_int8_temporal_conv_uses_the_taps_the_length_reaches(length):
    torch.manual_seed(0)
    conv = TemporalConv(24, 16, 5)
    with torch.no_grad():
        conv.weight[:, [0, 4]] *= 50  # the outer taps: wrong ones picked would show at once
    x = torch.randn(3, 24, length)
    got = Int8TemporalConv(conv)(x)
    assert got.shape == (3, 16, length)
    assert relative_error(got, conv(x)) < 0.03


@pytest.mark.parametrize("name", ["transdex", "dp3"])
def test_quantized_policy_acts_like_fp32_reproducibly(name):
    model = trained_model(name)
    quantized = quantize_int8(model)
    layers = [type(m) for m in quantized.modules()]
    assert Int8Linear in layers and Int8TemporalConv in layers and TemporalConv not in layers
    narrow = [m for m in quantized.modules() if isinstance(m, nn.Linear)]
    assert narrow and all(m.in_features < 16 for m in narrow)  # raw xyz (+ rgb) inputs stay fp32
    assert not any(isinstance(m, Int8Linear) for m in model.modules())  # the original is untouched

    frames = episode_frames(model, 4)
    runs = [Policy(m, seed=2, action_steps=1) for m in (model, quantized, quantized)]
    for frame in frames:
        fp32, int8, again = (policy.step(frame).action for policy in runs)
        np.testing.assert_array_equal(int8, again)
        scale = np.abs(fp32).max()
        assert np.abs(int8 - fp32).max() < 0.1 * scale and not np.array_equal(int8, fp32)


def test_load_policy_quantizes_on_the_cpu_only(tmp_path):
    path = tmp_path / "policy.pt"
    save_policy(path, "transdex", trained_model())
    _, model = load_policy(path, precision="int8")
    assert any(isinstance(m, Int8Linear) for m in model.modules())
    with pytest.raises(ConfigError, match="CPU only"):
        load_policy(path, device="cuda", precision="int8")
    with pytest.raises(ConfigError, match="expected one of fp32, int8"):
        load_policy(path, precision="fp16")
    with pytest.raises(ConfigError, match="fp32 only"):
        load_policy(path, precision="int8", compile=True)
