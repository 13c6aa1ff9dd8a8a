import math

import pytest
import torch
import torch.nn.functional as F

from formats.errors import ConfigError
from transdex.models.registry import build_policy, policy_config
from transdex.models.unet1d import ConditionalUNet1D, TemporalConv, UNet1DConfig

CONFIG = UNet1DConfig(input_dim=16, cond_dim=12, down_dims=(16, 32, 64), step_embed_dim=16, num_groups=4)


def test_output_shape_is_the_input_shape():
    net = ConditionalUNet1D(CONFIG)
    g = torch.Generator().manual_seed(0)
    x, cond = torch.randn(3, 8, 16, generator=g), torch.randn(3, 12, generator=g)
    out = net(x, torch.tensor([0, 5, 9]), net.condition(cond))
    assert out.shape == (3, 8, 16)


def test_condition_and_step_change_the_output():
    net = ConditionalUNet1D(CONFIG)
    g = torch.Generator().manual_seed(1)
    x, c1, c2 = (
        torch.randn(1, 8, 16, generator=g),
        torch.randn(1, 12, generator=g),
        torch.randn(1, 12, generator=g),
    )
    k = torch.tensor([3])
    base = net(x, k, net.condition(c1))
    assert not torch.allclose(base, net(x, k, net.condition(c2)))
    assert not torch.allclose(base, net(x, torch.tensor([7]), net.condition(c1)))


def test_batch_items_are_independent():
    net = ConditionalUNet1D(CONFIG)
    g = torch.Generator().manual_seed(2)
    x, cond = torch.randn(2, 8, 16, generator=g), torch.randn(2, 12, generator=g)
    both = net(x, torch.tensor([4, 4]), net.condition(cond))
    one = net(x[:1], torch.tensor([4]), net.condition(cond[:1]))
    torch.testing.assert_close(both[:1], one, atol=1e-5, rtol=1e-5)


def test_rejects_a_horizon_that_cannot_be_halved():
    net = ConditionalUNet1D(CONFIG)
    with pytest.raises(ValueError, match="multiple of 4"):
        net(torch.zeros(1, 6, 16), torch.tensor([0]), net.condition(torch.zeros(1, 12)))


def test_rejects_groups_that_do_not_divide():
    with pytest.raises(ConfigError, match="down_dims"):
        UNet1DConfig(down_dims=(12, 32), num_groups=8)


@pytest.mark.parametrize("T", [2, 8])
def test_temporal_conv_is_a_same_length_conv1d(T: int):
    conv = TemporalConv(6, 5, kernel_size=5)
    x = torch.randn(3, 6, T, generator=torch.Generator().manual_seed(3))
    expected = F.conv1d(
        x, conv.weight.permute(0, 2, 1), conv.bias, padding=2
    )  # weight stored (C_out, K, C_in)
    torch.testing.assert_close(conv(x), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("T", [2, 8])
def test_temporal_conv_gradients_are_conv1d_s_and_the_input_s_is_contiguous(T: int):
    """The Mish backward before a TemporalConv is fast only on a gradient in its own (B, C, T) layout."""
    conv = TemporalConv(6, 5, kernel_size=5)
    x = torch.randn(3, 6, T, generator=torch.Generator().manual_seed(4))
    weight = conv.weight.detach().permute(0, 2, 1).clone().requires_grad_(True)
    upstream = torch.randn(3, 5, T, generator=torch.Generator().manual_seed(5))
    grads = []
    for forward, param in (
        (conv, conv.weight),
        (lambda v: F.conv1d(v, weight, conv.bias, padding=2), weight),
    ):
        inputs = x.clone().requires_grad_(True)
        hidden = inputs * 1.0  # a leaf's .grad is copied into its layout; the hook sees the gradient as given
        given = []
        hidden.register_hook(given.append)
        (forward(hidden) * upstream).sum().backward()
        grads.append((given[0], param.grad))
    (grad_in, grad_w), (expected_in, expected_w) = grads
    assert grad_in.is_contiguous()
    torch.testing.assert_close(grad_in, expected_in, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(grad_w, expected_w.permute(0, 2, 1), atol=1e-5, rtol=1e-5)


def test_policy_init_gives_temporal_convs_their_fan_in_uniform():
    """reset_parameters re-draws every TemporalConv from U(+-1/sqrt(K C_in)), not the N(0, 0.02) of free parameters."""
    policy = build_policy("dp3", policy_config("dp3", "tiny"), torch.Generator().manual_seed(0))
    convs = [m for m in policy.modules() if isinstance(m, TemporalConv)]
    assert convs
    for conv in convs:
        weight, bias = conv.weight.detach(), conv.bias.detach()
        bound = 1.0 / math.sqrt(conv.weight.shape[1] * conv.weight.shape[2])
        assert weight.abs().max() <= bound and bias.abs().max() <= bound
        assert float(weight.std()) == pytest.approx(bound / math.sqrt(3), rel=0.25)  # uniform's std, not 0.02
