"""The shared point encoder's max-pool against its definition by ``amax``: outputs and gradients."""

import pytest
import torch

from transdex.models.blocks import PointCloudEncoder


def pooled_by_amax(
    encoder: PointCloudEncoder, points: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    """The definition cloud by cloud: each channel's largest value over the kept points (zeros for none)."""
    h = encoder.point_mlp(points)
    kept = torch.ones(h.shape[:2], dtype=torch.bool) if mask is None else mask
    pooled = [h[b, kept[b]].amax(dim=0) if kept[b].any() else h.new_zeros(h.shape[-1]) for b in range(len(h))]
    return encoder.projection(torch.stack(pooled))


@pytest.mark.parametrize("masked", [False, True])
def test_the_max_pool_gives_amax_outputs_and_gradients(masked):
    torch.manual_seed(0)
    encoder = PointCloudEncoder(3, (16, 32), 8)
    points = torch.randn(4, 50, 3)
    # Duplicated points tie before and after the ReLU; an all-padding cloud pools to zeros.
    points[:, 10:20] = points[:, :10]
    mask = torch.rand(4, 50) < 0.6 if masked else None
    if masked:
        mask[3] = False
    gradients = []
    for forward in (encoder, lambda p, m: pooled_by_amax(encoder, p, m)):
        encoder.zero_grad()
        inputs = points.clone().requires_grad_(True)
        out = forward(inputs, mask)
        (out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
        gradients.append((out.detach(), inputs.grad, [p.grad.clone() for p in encoder.parameters()]))
    (out, grad_in, grad_w), (expected, expected_in, expected_w) = gradients
    torch.testing.assert_close(out, expected, rtol=0, atol=0)
    torch.testing.assert_close(grad_w, expected_w, rtol=1e-6, atol=1e-7)
    # amax splits a tie's gradient between the duplicates, max gives it to one: their sum is the same.
    torch.testing.assert_close(
        grad_in[:, :10] + grad_in[:, 10:20], expected_in[:, :10] + expected_in[:, 10:20]
    )
    torch.testing.assert_close(grad_in[:, 20:], expected_in[:, 20:], rtol=0, atol=0)
