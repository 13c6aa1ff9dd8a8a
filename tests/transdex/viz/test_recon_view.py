"""Tests of transdex/viz/recon_view.py with a network pre-trained for a few steps on a toy corpus."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from factories import rrd_verify, write_toy_corpus
from viz_factories import entity_paths, read_column, train_pretrain_checkpoint, write_dataset

from formats.errors import ConfigError
from transdex.evaluation.recon import ReconEvalConfig, evaluate_recon
from transdex.models.reconstruction import num_visible
from transdex.training.corpus_dataset import Corpus, normalize_input
from transdex.training.pretrain import load_network
from transdex.viz.recon_view import reconstruct_sample, write_recon_frame_view, write_recon_view

FAST = ReconEvalConfig(num_queries=2000, num_points=150, sweep_ratios=())


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("recon")
    corpus = write_toy_corpus(root / "corpus.zarr", num_samples=6, n=192, m=192, splits=[0, 0, 0, 0, 2, 3])
    return train_pretrain_checkpoint(corpus, root / "run", steps=3), corpus


def test_samples_side_by_side_with_the_scores_of_eval_recon(trained, tmp_path):
    checkpoint, corpus = trained
    view = write_recon_view(checkpoint, corpus, [4, 5, 1], tmp_path / "recon.rrd", config=FAST)
    result = rrd_verify(view.path)
    assert result.returncode == 0, result.stderr
    paths = entity_paths(view.path)
    for row in (4, 5, 1):
        assert {
            f"/sample_{row}/input/hand_object_cloud",
            f"/sample_{row}/input/noisy_object_points",
            f"/sample_{row}/patches/visible",
            f"/sample_{row}/patches/masked",
            f"/sample_{row}/output/reconstruction",
            f"/sample_{row}/output/ground_truth",
        } <= paths
    assert {"/scores/table", "/scores/cd_l2"} <= paths
    report = evaluate_recon(checkpoint, corpus, "test", config=FAST, sweep=False, out_dir=tmp_path / "eval")
    assert view.mask_ratio == report.mask_ratio == 0.7
    assert view.scores[:2] == report.samples  # rows 4 and 5 are the test split
    bars = read_column(view.path, "scores/cd_l2", "BarChart:values", static=True)
    assert len(bars) == 1 and bars[0] is not None


def test_visible_and_masked_patches_split_the_input(trained):
    checkpoint, corpus = trained
    network, run_config, _ = load_network(checkpoint)
    inputs, objects = Corpus.open(corpus).read(np.array([2]))
    rng = np.random.default_rng(0)
    points, _, _, _ = normalize_input(inputs[0], objects[0], run_config.data.num_input_points, rng)
    prediction, kept, confidence, visible, masked = reconstruct_sample(
        network, points, 0.5, FAST, rng, torch.Generator().manual_seed(1), "cpu"
    )
    assert not (visible & masked).any() and visible.any() and masked.any()
    assert len(confidence) == len(prediction) <= FAST.num_points
    assert kept >= len(prediction) and (confidence > FAST.threshold).all()
    # 8 patches of 8 points at ratio 0.5: 4 visible patches, at most 32 of the 64 points among them.
    assert num_visible(8, 0.5) == 4 and 0 < visible.sum() <= 32


def test_a_dataset_frame_is_reconstructed_without_ground_truth(trained, tmp_path):
    checkpoint, _ = trained
    dataset = write_dataset(tmp_path / "pour.zarr", episodes=(4,))
    view = write_recon_frame_view(checkpoint, dataset, 2, tmp_path / "frame.rrd", mask_ratio=0.5, config=FAST)
    assert rrd_verify(view.path).returncode == 0 and view.scores == [] and view.mask_ratio == 0.5
    paths = entity_paths(view.path)
    assert {
        "/frame_2/input/hand_object_cloud",
        "/frame_2/patches/visible",
        "/frame_2/output/reconstruction",
    } <= paths
    assert not any("ground_truth" in path or path.startswith("/scores") for path in paths)


def test_bad_arguments_are_one_line_errors(trained, tmp_path):
    checkpoint, corpus = trained
    with pytest.raises(ConfigError, match=r"^config: indices: row 6, expected 0 <= row < 6 \(corpus.zarr\)$"):
        write_recon_view(checkpoint, corpus, [0, 6], tmp_path / "recon.rrd", config=FAST)
    with pytest.raises(ConfigError, match=r"^config: mask_ratio: 1.0, expected in \[0, 1\)$"):
        write_recon_view(checkpoint, corpus, [0], tmp_path / "recon.rrd", 1.0, config=FAST)
    with pytest.raises(ConfigError, match=r"^config: indices: empty"):
        write_recon_view(checkpoint, corpus, [], tmp_path / "recon.rrd", config=FAST)
    assert not (tmp_path / "recon.rrd").exists()
