import pytest
import torch

from formats.errors import ConfigError
from transdex.models.unet1d import ConditionalUNet1D, UNet1DConfig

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
    x, c1, c2 = torch.randn(1, 8, 16, generator=g), torch.randn(1, 12, generator=g), torch.randn(1, 12, generator=g)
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
