"""Tests of transdex/evaluation/recon.py on a toy corpus and a network trained for a few steps."""

import json
from pathlib import Path

import numpy as np
import pytest
from factories import tiny_pretrain_config, write_toy_corpus

from formats.errors import ConfigError
from transdex.evaluation.recon import ReconEvalConfig, evaluate_recon
from transdex.training.pretrain import train_pretrain

FAST = ReconEvalConfig(num_queries=1500, num_points=100, sweep_ratios=(0.0, 0.5, 0.9), threshold=0.45)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("recon")
    corpus = write_toy_corpus(root / "corpus.zarr")
    config = tiny_pretrain_config(total_steps=15)
    summary = train_pretrain(config, corpus, root / "run")
    return summary.checkpoint_path, corpus


def test_report_has_categories_held_out_sweep_and_files(trained, tmp_path):
    checkpoint, corpus = trained
    report = evaluate_recon(checkpoint, corpus, "test", config=FAST, out_dir=tmp_path)
    assert report.mask_ratio == 0.7 and report.overall.count == 3  # rows 2 (sphere), 13, 15 (cylinders)
    assert report.held_out_category == "cylinder" and report.held_out.count == 2
    assert set(report.per_category) == {"sphere", "cylinder"}
    assert [s["mask_ratio"] for s in report.sweep] == [0.0, 0.5, 0.9]
    scored = [s for s in report.samples if not np.isnan(s.cd_l2)]
    assert len(scored) + report.overall.num_empty == 3
    if scored:
        assert report.overall.cd_l2 == pytest.approx(np.mean([s.cd_l2 for s in scored]))
        assert all(s.cd_l2 > 0 and 0 <= s.f_score <= 1 for s in scored)
    text = (tmp_path / "report.md").read_text()
    assert "cylinder (held out)" in text and "## Mask-ratio sweep" in text
    assert (tmp_path / "mask_sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "report.json").read_text())["held_out"]["count"] == 2


def test_same_inputs_give_the_same_report_and_bad_arguments_fail(trained, tmp_path):
    checkpoint, corpus = trained
    a = evaluate_recon(checkpoint, corpus, "val", 0.5, config=FAST, sweep=False, out_dir=tmp_path / "a")
    b = evaluate_recon(checkpoint, corpus, "val", 0.5, config=FAST, sweep=False, out_dir=tmp_path / "b")
    assert a.samples == b.samples and a.sweep == [] and a.plot_path is None
    with pytest.raises(ConfigError, match="split"):
        evaluate_recon(checkpoint, corpus, "validation", config=FAST, out_dir=tmp_path)
    with pytest.raises(ConfigError, match="mask_ratio"):
        evaluate_recon(checkpoint, corpus, "val", 1.0, config=FAST, out_dir=tmp_path)
