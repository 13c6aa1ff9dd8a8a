"""Tests of transdex/evaluation/metrics.py against brute-force numpy."""

import numpy as np
import pytest

from transdex.evaluation.metrics import chamfer_l2, f_score


def _pairwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1))


def test_chamfer_and_fscore_match_brute_force():
    rng = np.random.default_rng(0)
    pred, gt = rng.random((50, 3)), rng.random((70, 3)) * 1.1
    d = _pairwise(pred, gt)
    assert chamfer_l2(pred, gt) == pytest.approx((d.min(1) ** 2).mean() + (d.min(0) ** 2).mean(), rel=1e-12)
    tau = 0.1
    precision, recall = (d.min(1) < tau).mean(), (d.min(0) < tau).mean()
    score = f_score(pred, gt, tau)
    assert score.precision == pytest.approx(precision) and score.recall == pytest.approx(recall)
    assert score.f_score == pytest.approx(2 * precision * recall / (precision + recall))


def test_identical_clouds_score_perfectly_and_a_shift_is_measured():
    cloud = np.random.default_rng(1).random((40, 3))
    assert chamfer_l2(cloud, cloud) == 0.0 and f_score(cloud, cloud, 1e-6).f_score == 1.0
    # A single point moved by 0.5 along x, far from the rest: both directions see 0.25.
    assert chamfer_l2(np.zeros((1, 3)), np.array([[0.5, 0, 0]])) == pytest.approx(0.5)
    assert f_score(np.zeros((1, 3)), np.array([[0.5, 0, 0]]), 0.1).f_score == 0.0
