"""Tests of transdex/corpus/queries.py on a unit sphere, whose geometry is known."""

import numpy as np
import pytest

from formats.errors import ConfigError
from transdex.corpus.queries import IGNORED, NEGATIVE, POSITIVE, QueryConfig, label_negatives, make_queries
from transdex.geometry.fps import farthest_point_sample


def _sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


@pytest.fixture
def sphere():
    rng = np.random.default_rng(0)
    object_points = _sphere(2048, rng)
    positives = object_points[farthest_point_sample(object_points, 500)]
    directions = positives[:20]
    return object_points, positives, directions


def test_paper_rule_flips_surface_negatives_and_keeps_far_ones(sphere):
    object_points, positives, directions = sphere
    near = np.concatenate([directions * (1 + 1e-4), directions * (1 - 1e-4)])
    far = np.concatenate([directions * 1.5, directions * 0.3, np.zeros((1, 3), np.float32)])
    labels = label_negatives(
        np.concatenate([near, far]), positives, object_points, QueryConfig(rule="relabel")
    )
    assert (labels[: len(near)] == POSITIVE).all()
    assert (labels[len(near) :] == NEGATIVE).all()


def test_authors_rule_ignores_surface_negatives_and_keeps_far_ones(sphere):
    object_points, positives, directions = sphere
    near = directions * (1 + 1e-3)
    far = directions * 1.3
    labels = label_negatives(
        np.concatenate([near, far]), positives, object_points, QueryConfig(rule="ignore")
    )
    assert (labels[: len(near)] == IGNORED).all()
    assert (labels[len(near) :] == NEGATIVE).all()


def test_relabel_threshold_is_the_minimum_positive_spacing():
    # Positives on a line with spacings 0.3 and 0.1: a negative 0.09 away flips, 0.11 away does not.
    positives = np.array([[0, 0, 0], [0.3, 0, 0], [0.4, 0, 0]], dtype=np.float32)
    negatives = np.array([[0, 0.09, 0], [0, 0.11, 0]], dtype=np.float32)
    labels = label_negatives(negatives, positives, positives, QueryConfig(rule="relabel"))
    assert labels.tolist() == [POSITIVE, NEGATIVE]


def test_make_queries_counts_box_and_determinism():
    rng = np.random.default_rng(1)
    object_points = _sphere(1024, rng) * 0.5
    hand = rng.uniform(0.4, 0.9, (200, 3)).astype(np.float32)
    inputs = np.concatenate([hand, object_points[:600]])
    config = QueryConfig(num_positive=100, num_negative=400, box_padding=0.1)
    a = make_queries(inputs, object_points, config, np.random.default_rng(5))
    b = make_queries(inputs, object_points, config, np.random.default_rng(5))
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.points.shape == (500, 3) and a.points.dtype == np.float32 and a.labels.dtype == np.int8
    assert (a.labels[:100] == POSITIVE).all()
    # Positives are object points; negatives lie in the padded box of input + object.
    assert np.isin(a.points[:100].view("V12"), object_points.view("V12")).all()
    low, high = (
        np.minimum(inputs.min(0), object_points.min(0)),
        np.maximum(inputs.max(0), object_points.max(0)),
    )
    pad = 0.1 * (high - low)
    assert (a.points[100:] >= low - pad - 1e-6).all() and (a.points[100:] <= high + pad + 1e-6).all()
    # With 100 FPS positives on this sphere the relabelled shell is about 10% of the box volume.
    assert 0.8 < (a.labels[100:] == NEGATIVE).mean() < 1.0


def test_query_config_rejects_bad_counts():
    with pytest.raises(ConfigError, match="num_positive"):
        QueryConfig(num_positive=1)
