"""Tests of transdex/models/reconstruction.py: no leak of masked patches, losses, encoder export."""

import dataclasses

import pytest
import torch

from formats.errors import ConfigError, FormatError
from transdex.models.reconstruction import (
    ReconstructionConfig,
    ReconstructionEncoder,
    ReconstructionNetwork,
    classification_loss,
    cpu,
    fourier_features,
    nt_xent,
    paper,
    random_visible,
)

TINY = ReconstructionConfig(
    num_points=128,
    num_groups=8,
    group_size=16,
    embed_dim=32,
    depth=2,
    num_heads=2,
    pre_encoder_width=32,
    moco_queue=8,
)


def _inputs(batch: int = 2, queries: int = 50):
    g = torch.Generator().manual_seed(0)
    points = torch.rand(batch, 128, 3, generator=g) * 2 - 1
    return points, torch.rand(batch, queries, 3, generator=g) * 2 - 1


def test_moving_masked_patches_changes_nothing_and_moving_visible_ones_does():
    network = ReconstructionNetwork(TINY, generator=torch.Generator().manual_seed(1)).eval()
    points, queries = _inputs()
    patches, centers = network.encoder.group(points)
    visible = random_visible(2, 8, 0.75, torch.Generator().manual_seed(7), points.device)  # 2 of 8 visible
    masked = torch.ones(2, 8, dtype=torch.bool)
    masked[torch.arange(2)[:, None], visible] = False
    base = network.forward_patches(patches, centers, visible, queries)
    moved_patches, moved_centers = patches.clone(), centers.clone()
    moved_patches[masked] = torch.randn_like(moved_patches[masked]) * 100  # anywhere
    moved_centers[masked] = torch.randn_like(moved_centers[masked]) * 100
    same = network.forward_patches(moved_patches, moved_centers, visible, queries)
    assert torch.equal(base.logits, same.logits) and torch.equal(base.cls, same.cls)
    nudged = patches.clone()
    nudged[~masked] += 0.05
    other = network.forward_patches(nudged, centers, visible, queries)
    assert not torch.allclose(base.logits, other.logits) and not torch.allclose(base.cls, other.cls)


def test_forward_shapes_loss_terms_and_seeded_masks():
    network = ReconstructionNetwork(TINY, generator=torch.Generator().manual_seed(1))
    points, queries = _inputs()
    labels = torch.randint(-1, 2, (2, 50), generator=torch.Generator().manual_seed(2))
    a = network(points, queries, labels, generator=torch.Generator().manual_seed(3))
    b = network(points, queries, labels, generator=torch.Generator().manual_seed(3))
    assert a.logits.shape == (2, 50) and a.cls.shape == (2, 32)
    assert torch.equal(a.loss, b.loss)
    assert float(a.loss.detach()) == pytest.approx(
        float(a.recon_loss + TINY.contrastive_weight * a.contrastive_loss), rel=1e-6
    )
    a.loss.backward()
    assert all(p.grad is not None for p in network.parameters() if p.requires_grad)


def test_ignored_queries_do_not_count_and_focal_downweights_easy_ones():
    logits = torch.tensor([[4.0, -4.0, 100.0]])
    labels = torch.tensor([[1, 0, -1]])
    bce = classification_loss(logits, labels, TINY)
    assert bce == pytest.approx(float(torch.nn.functional.softplus(torch.tensor(-4.0))), rel=1e-5)
    focal = classification_loss(logits, labels, dataclasses.replace(TINY, focal=True))
    assert focal < bce / 100


def test_nt_xent_prefers_matching_views():
    z = torch.nn.functional.normalize(torch.randn(4, 8, generator=torch.Generator().manual_seed(0)), dim=-1)
    assert nt_xent(z, z, 0.07) < nt_xent(z, z.roll(1, dims=0), 0.07)


def test_moco_fills_its_queue_and_updates_the_key_encoder():
    network = ReconstructionNetwork(
        dataclasses.replace(TINY, contrastive="moco"), torch.Generator().manual_seed(1)
    )
    points, queries = _inputs(batch=3)
    labels = torch.zeros(3, 50, dtype=torch.long)
    before = network.key_encoder.cls_token.clone()
    with torch.no_grad():
        network.encoder.cls_token.add_(1.0)
    for step in range(4):
        network(points, queries, labels, generator=torch.Generator().manual_seed(step))
    assert int(network.queue_filled) == 8 and int(network.queue_ptr) == 12 % 8
    assert not torch.equal(before, network.key_encoder.cls_token)


def test_encoder_exports_and_loads_alone(tmp_path):
    network = ReconstructionNetwork(TINY, generator=torch.Generator().manual_seed(1)).eval()
    points, _ = _inputs()
    path = tmp_path / "encoder.pt"
    network.encoder.save(path)
    loaded = ReconstructionEncoder.load(path).eval()
    a, b = network.encoder.encode(points * 0.1 + 3.0), loaded.encode(points * 0.1 + 3.0)
    assert torch.equal(a.cls, b.cls) and a.tokens.shape == (2, 8, 32) and a.centers.shape == (2, 8, 3)
    # encode normalises to the unit sphere first: a moved and scaled cloud encodes the same.
    torch.testing.assert_close(
        loaded.encode(points).cls, loaded.encode(points * 0.05 - 1).cls, atol=2e-5, rtol=1e-4
    )
    with pytest.raises(FormatError, match="kind"):
        from transdex.checkpoint import load_checkpoint

        load_checkpoint(path, kind="pretrain_run")


def test_fourier_features_of_the_queries():
    points = torch.tensor([[0.25, -0.5, 1.0]])
    assert torch.equal(fourier_features(points, 0), points)
    features = fourier_features(points, 2)  # xyz, sin(pi x), sin(2 pi x), cos(pi x), cos(2 pi x)
    angles = torch.pi * torch.tensor([0.25, -0.5, 1.0, 0.5, -1.0, 2.0])
    torch.testing.assert_close(features, torch.cat([points[0], angles.sin(), angles.cos()])[None])
    # The decoder takes them: a network with octaves trains like the plain one.
    network = ReconstructionNetwork(
        dataclasses.replace(TINY, query_frequencies=4), generator=torch.Generator().manual_seed(1)
    )
    points, queries = _inputs()
    out = network(
        points, queries, torch.ones(2, 50, dtype=torch.long), generator=torch.Generator().manual_seed(3)
    )
    assert out.logits.shape == (2, 50)
    out.loss.backward()
    assert network.decoder.query_embed.net[0].weight.grad.shape == (128, 3 + 6 * 4)


def test_config_checks_and_presets():
    with pytest.raises(ConfigError, match="embed_dim"):
        ReconstructionConfig(embed_dim=100, num_heads=6)
    with pytest.raises(ConfigError, match="mask_ratio_range"):
        ReconstructionConfig(mask_ratio_range=(0.8, 0.2))
    with pytest.raises(ConfigError, match="query_frequencies"):
        ReconstructionConfig(query_frequencies=-1)
    assert (paper().embed_dim, paper().depth, paper().num_heads, paper().num_groups) == (384, 12, 6, 64)
    assert paper().contrastive == "moco" and cpu().contrastive == "ntxent" and cpu().embed_dim < 384


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_gpu_forward_matches_cpu():
    network = ReconstructionNetwork(TINY, generator=torch.Generator().manual_seed(1)).eval()
    points, queries = _inputs()
    cpu_out = network(points, queries, mask_ratio=0.5, generator=torch.Generator().manual_seed(3))
    gpu_out = network.cuda()(
        points.cuda(), queries.cuda(), mask_ratio=0.5, generator=torch.Generator().manual_seed(3)
    )
    torch.testing.assert_close(gpu_out.logits.cpu(), cpu_out.logits, atol=1e-3, rtol=1e-3)
