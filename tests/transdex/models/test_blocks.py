"""The shared point encoder's max-pool against its definitions: outputs and gradients."""

import pytest
import torch

from transdex.models.blocks import PointCloudEncoder


def pooled_by_amax(
    encoder: PointCloudEncoder, points: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    """The definition cloud by cloud: each channel's largest value over the kept points (zeros for none),
    the ReLU on every point before the pool."""
    h = torch.relu(encoder.point_mlp(points))
    kept = torch.ones(h.shape[:2], dtype=torch.bool) if mask is None else mask
    pooled = [h[b, kept[b]].amax(dim=0) if kept[b].any() else h.new_zeros(h.shape[-1]) for b in range(len(h))]
    return encoder.projection(torch.stack(pooled))


def relu_before_the_pool(
    encoder: PointCloudEncoder, points: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    """The encoder as it was: the ReLU on every point, then the same max-pool."""
    h = torch.relu(encoder.point_mlp(points))
    if mask is not None:
        h = h.masked_fill(~mask[..., None], float("-inf"))
    pooled = h.max(dim=1).values
    if mask is not None:
        pooled = torch.where(mask.any(dim=1, keepdim=True), pooled, torch.zeros_like(pooled))
    return encoder.projection(pooled)


def outputs_and_gradients(masked: bool, definition) -> list[list[torch.Tensor]]:
    """[output, input gradient, parameter gradients...] of the encoder and of ``definition`` on clouds with
    duplicated points (they tie before and after the ReLU) and, if masked, an all-padding cloud."""
    torch.manual_seed(0)
    encoder = PointCloudEncoder(3, (16, 32), 8)
    points = torch.randn(4, 50, 3)
    points[:, 10:20] = points[:, :10]
    mask = torch.rand(4, 50) < 0.6 if masked else None
    if masked:
        mask[3] = False
    results = []
    for forward in (encoder, lambda p, m: definition(encoder, p, m)):
        encoder.zero_grad()
        inputs = points.clone().requires_grad_(True)
        out = forward(inputs, mask)
        (out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
        results.append([out.detach(), inputs.grad, *[p.grad.clone() for p in encoder.parameters()]])
    return results


@pytest.mark.parametrize("masked", [False, True])
def test_the_max_pool_gives_amax_outputs_and_gradients(masked):
    (out, grad_in, *grad_w), (expected, expected_in, *expected_w) = outputs_and_gradients(
        masked, pooled_by_amax
    )
    torch.testing.assert_close(out, expected, rtol=0, atol=0)
    torch.testing.assert_close(grad_w, expected_w, rtol=1e-6, atol=1e-7)
    # amax splits a tie's gradient between the duplicates, max gives it to one: their sum is the same.
    torch.testing.assert_close(
        grad_in[:, :10] + grad_in[:, 10:20], expected_in[:, :10] + expected_in[:, 10:20]
    )
    torch.testing.assert_close(grad_in[:, 20:], expected_in[:, 20:], rtol=0, atol=0)


@pytest.mark.parametrize("masked", [False, True])
def test_the_relu_after_the_pool_gives_the_same_bits_as_before_it(masked):
    """max_n relu(h_n) = relu(max_n h_n): the output and every gradient bit for bit, ties and padding included."""
    for got, expected in zip(*outputs_and_gradients(masked, relu_before_the_pool)):
        assert torch.equal(got, expected)
