"""Tests of formats/stats.py: exact statistics, batch-independence, bounded deterministic subsample."""

import numpy as np
import pytest

from formats.stats import STAT_NAMES, RunningStats, stats_to_dict


def _accumulate(values: np.ndarray, splits: list[int], reservoir_size: int = 2**17) -> RunningStats:
    stats = RunningStats(values.shape[1], reservoir_size=reservoir_size)
    for batch in np.split(values, splits):
        stats.update(batch)
    return stats


def test_exact_statistics_match_numpy():
    values = np.random.default_rng(0).normal(3.0, 2.0, size=(5000, 4)).astype(np.float32)
    stats = _accumulate(values, [7, 1000, 1001, 4000])
    reference = values.astype(np.float64)
    assert stats.exact_quantiles
    np.testing.assert_array_equal(stats.min, reference.min(axis=0))
    np.testing.assert_array_equal(stats.max, reference.max(axis=0))
    np.testing.assert_allclose(stats.mean, reference.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(stats.std, reference.std(axis=0), rtol=1e-12)
    np.testing.assert_array_equal(stats.quantile(0.01), np.quantile(reference, 0.01, axis=0))
    np.testing.assert_array_equal(stats.quantile(0.5), np.quantile(reference, 0.5, axis=0))


def test_subsample_is_deterministic_and_independent_of_batches():
    values = np.random.default_rng(1).uniform(0.0, 1.0, size=(60_000, 2))
    one = _accumulate(values, [], reservoir_size=4096)
    many = _accumulate(values, [100, 5000, 5001, 33_333], reservoir_size=4096)
    assert not one.exact_quantiles
    for level in (0.01, 0.5, 0.99):
        np.testing.assert_array_equal(one.quantile(level), many.quantile(level))
        # A uniform subsample of k = 4096 puts the level-q quantile within 4 sigma = 4 sqrt(q (1 - q) / k).
        sigma = np.sqrt(level * (1 - level) / 4096)
        np.testing.assert_allclose(one.quantile(level), np.quantile(values, level, axis=0), atol=4 * sigma)
    np.testing.assert_array_equal(one.min, values.min(axis=0))


def test_mean_and_std_stay_accurate_with_a_large_offset():
    # Raw sums of squares would lose every digit of this variance; the pairwise update keeps them.
    values = 1e8 + np.random.default_rng(2).normal(0.0, 1e-3, size=(10_000, 1))
    stats = _accumulate(values, list(range(100, 10_000, 100)))
    np.testing.assert_allclose(stats.std, values.std(axis=0), rtol=1e-6)


def test_stats_to_dict_gives_every_name_per_channel():
    stats = _accumulate(np.arange(12, dtype=np.float64).reshape(4, 3), [])
    document = stats_to_dict(stats)
    assert list(document) == list(STAT_NAMES)
    assert document["min"] == [0.0, 1.0, 2.0]
    assert document["q50"] == [4.5, 5.5, 6.5]
    assert all(len(values) == 3 and all(type(v) is float for v in values) for values in document.values())


def test_rejects_wrong_shape_and_empty_statistics():
    stats = RunningStats(3)
    with pytest.raises(ValueError, match=r"values of shape \(4, 2\), expected \(N, 3\)"):
        stats.update(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="no samples"):
        _ = stats.mean


def test_a_pass_resumed_from_its_state_gives_the_same_bytes():
    rng = np.random.default_rng(3)
    batches = [rng.normal(size=(n, 4)) for n in (50, 70, 30)]
    whole = RunningStats(4, reservoir_size=64)
    for batch in batches:
        whole.update(batch)
    first = RunningStats(4, reservoir_size=64)
    first.update(batches[0])
    resumed = RunningStats.from_state(first.state(), reservoir_size=64)
    for batch in batches[1:]:
        resumed.update(batch)
    assert stats_to_dict(resumed) == stats_to_dict(whole)
    broken = first.state() | {"reservoir": np.zeros((3, 4))}
    with pytest.raises(ValueError, match="'reservoir': shape"):
        RunningStats.from_state(broken, reservoir_size=64)
