"""Tests of transdex/training/sampler.py: the index table against a frame-by-frame construction, the split."""

from __future__ import annotations

import numpy as np
import pytest

from formats.errors import ConfigError
from transdex.training.sampler import episode_of, sequence_indices, train_val_split

ENDS = np.array([5, 6, 14, 17])  # episodes of 5, 1, 8 and 3 frames


def brute_force(ends, obs_T, horizon, offset, pad_before, pad_after, mask=None):
    """Every (episode, current frame) written out: keep it if its padding stays within the bounds."""
    rows, start = [], 0
    for e, end in enumerate(ends):
        for t in range(start, end):
            frames = [t + k for k in range(-(obs_T - 1), 1)] + [t - offset + k for k in range(horizon)]
            before, after = start - min(frames), max(frames) - (end - 1)
            if (mask is None or mask[e]) and before <= pad_before and after <= pad_after:
                rows.append([min(max(f, start), end - 1) for f in frames])
        start = end
    return np.array(rows, dtype=np.int64).reshape(-1, obs_T + horizon)


@pytest.mark.parametrize(
    "obs_T, horizon, offset, pad_before, pad_after",
    [
        (3, 8, 0, 2, 7),  # TransDex: targets from the current frame on, diffusion_policy's padding
        (2, 16, 1, 1, 7),  # DP3: targets from the first observed frame on
        (2, 4, 1, 0, 0),  # no padding at all
        (1, 1, 0, 0, 0),
        (3, 4, 0, 10, 10),  # more padding allowed than a window can use
    ],
)
def test_index_table_matches_brute_force(obs_T, horizon, offset, pad_before, pad_after):
    table = sequence_indices(ENDS, obs_T, horizon, offset, pad_before, pad_after)
    np.testing.assert_array_equal(table, brute_force(ENDS, obs_T, horizon, offset, pad_before, pad_after))
    assert table.dtype == np.int64


def test_padding_repeats_the_first_and_last_frame():
    table = sequence_indices([4], obs_T=3, horizon=4, action_offset=0, pad_before=2, pad_after=3)
    np.testing.assert_array_equal(table[0], [0, 0, 0, 0, 1, 2, 3])  # obs 0,0,0 (t=0), targets 0..3
    np.testing.assert_array_equal(table[-1], [1, 2, 3, 3, 3, 3, 3])  # t=3: targets repeat the last frame
    assert len(table) == 4  # every frame is a current frame once


def test_episode_mask_keeps_only_the_marked_episodes():
    mask = np.array([True, False, False, True])
    table = sequence_indices(ENDS, 2, 4, 0, 1, 3, mask)
    np.testing.assert_array_equal(table, brute_force(ENDS, 2, 4, 0, 1, 3, mask))
    assert set(episode_of(ENDS, table[:, 1]).tolist()) == {0, 3}


def test_bad_windows_are_config_errors():
    with pytest.raises(ConfigError, match="action_offset"):
        sequence_indices(ENDS, 2, 4, 4, 0, 0)
    with pytest.raises(ConfigError, match="pad_before"):
        sequence_indices(ENDS, 2, 4, 0, -1, 0)


def test_split_is_deterministic_disjoint_and_bounded():
    first = train_val_split(20, 0.2, seed=3)
    assert first.dtype == np.bool_ and first.sum() == 4
    np.testing.assert_array_equal(first, train_val_split(20, 0.2, seed=3))
    assert not np.array_equal(first, train_val_split(20, 0.2, seed=4))
    train = ~first
    assert not (train & first).any() and (train | first).all()
    assert train_val_split(2, 0.1, 0).sum() == 1  # at least one held out ...
    assert train_val_split(3, 0.9, 0).sum() == 2  # ... and at least one kept
    assert train_val_split(1, 0.5, 0).sum() == 0 and train_val_split(10, 0.0, 0).sum() == 0
    with pytest.raises(ConfigError, match="val_ratio"):
        train_val_split(10, 1.0, 0)
