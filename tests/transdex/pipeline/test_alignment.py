"""Tests of transdex/pipeline/alignment.py."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transdex.pipeline.alignment import (
    Gap,
    align_nearest,
    dataset_clock,
    interpolate_linear,
    interpolate_pose,
)


def test_dataset_clock_is_a_regular_grid_including_the_end():
    clock = dataset_clock(2.0, 3.0, 10)
    assert clock.dtype == np.float64 and clock.shape == (11,)
    np.testing.assert_allclose(clock, 2.0 + np.arange(11) / 10)
    assert dataset_clock(0.0, 0.95, 10).shape == (10,)
    assert dataset_clock(0.0, 1000.0, 30)[-1] == 1000.0
    with pytest.raises(ValueError, match="fps=0"):
        dataset_clock(0.0, 1.0, 0)


def test_nearest_picks_the_closest_sample():
    stream_t = np.array([0.0, 0.1, 0.2, 0.3])
    aligned = align_nearest(stream_t, np.array([0.0, 0.04, 0.06, 0.14, 0.29, 0.33]), 0.1, stream="glove")
    assert aligned.indices.tolist() == [0, 0, 1, 1, 3, 3]
    assert aligned.valid.all() and aligned.gaps == []


def test_a_half_second_hole_gives_one_merged_gap():
    stream_t = np.arange(0.0, 3.0, 1 / 30)
    stream_t = stream_t[(stream_t < 1.0) | (stream_t > 1.5)]
    clock = dataset_clock(0.0, 2.9, 10)
    aligned = align_nearest(stream_t, clock, stream="camera/wrist")
    invalid_times = clock[~aligned.valid]
    np.testing.assert_allclose(invalid_times, [1.1, 1.2, 1.3, 1.4])
    assert aligned.gaps == [Gap(pytest.approx(1.1), pytest.approx(1.4), "camera/wrist")]


def test_frames_outside_the_stream_are_gaps():
    aligned = align_nearest(np.arange(1.0, 2.0, 0.1), dataset_clock(0.0, 3.0, 10), stream="tactile")
    assert [(round(g.start_s, 6), round(g.end_s, 6)) for g in aligned.gaps] == [(0.0, 0.8), (2.1, 3.0)]
    assert align_nearest(np.zeros(0), dataset_clock(0.0, 1.0, 2), 0.1, stream="tactile").valid.tolist() == [
        False,
        False,
        False,
    ]


def test_clock_offset_applied_by_the_caller_shifts_the_match():
    device_t = np.arange(0.0, 2.0, 0.05)
    offset_s = 0.52  # manifest clock offset: session = device + offset
    clock = dataset_clock(0.6, 1.2, 10)
    aligned = align_nearest(device_t + offset_s, clock, stream="tactile")
    np.testing.assert_allclose(device_t[aligned.indices] + offset_s, clock, atol=0.025 + 1e-9)
    assert aligned.indices[0] == 2


def test_linear_interpolation_of_a_line_is_exact():
    stream_t = np.arange(0.0, 1.0, 0.01)
    values = np.column_stack([3.0 * stream_t + 1.0, -stream_t]).astype(np.float32)
    clock = dataset_clock(0.005, 0.985, 30)
    aligned = interpolate_linear(stream_t, values, clock, stream="robot")
    assert aligned.values.dtype == np.float32 and aligned.valid.all()
    np.testing.assert_allclose(aligned.values[:, 0], 3.0 * clock + 1.0, rtol=1e-6)
    np.testing.assert_allclose(aligned.values[:, 1], -clock, atol=1e-6)


def test_linear_never_extrapolates_and_marks_far_neighbours():
    stream_t = np.array([0.0, 0.1, 0.2, 0.5, 0.6])
    values = stream_t[:, None] * 10
    aligned = interpolate_linear(
        stream_t, values, np.array([-0.05, 0.0, 0.15, 0.3, 0.6, 0.65]), 0.15, stream="robot"
    )
    assert aligned.valid.tolist() == [False, True, True, False, True, False]
    np.testing.assert_allclose(aligned.values[aligned.valid, 0], [0.0, 1.5, 6.0])
    assert np.isnan(aligned.values[~aligned.valid]).all()


def test_non_finite_rows_are_missing_samples():
    stream_t = np.arange(0.0, 1.0, 0.1)
    values = np.ones((10, 2))
    values[4:7, 1] = np.nan
    aligned = interpolate_linear(stream_t, values, stream_t, stream="robot")
    assert aligned.valid.tolist() == [True] * 4 + [False] * 3 + [True] * 3
    assert aligned.gaps == [Gap(pytest.approx(0.4), pytest.approx(0.6), "robot")]


def test_slerp_follows_a_constant_rotation_rate():
    stream_t = np.arange(0.0, 1.01, 0.1)
    angles = np.deg2rad(170.0) * stream_t  # steps of 17 degrees, far from the lerp regime
    quats = Rotation.from_rotvec(angles[:, None] * [0.0, 0.0, 1.0]).as_quat()  # xyzw
    quats[1::2] *= -1  # sign flips must not matter
    positions = np.column_stack([stream_t, 2 * stream_t, np.zeros_like(stream_t)])
    clock = dataset_clock(0.0, 1.0, 30)
    pose = interpolate_pose(stream_t, positions, quats, clock, stream="mocap")
    assert pose.valid.all()
    recovered = Rotation.from_quat(pose.quats_xyzw).as_rotvec()
    np.testing.assert_allclose(recovered[:, 2], np.deg2rad(170.0) * clock, atol=1e-9)
    np.testing.assert_allclose(pose.positions[:, 1], 2 * clock, atol=1e-12)


def test_occluded_mocap_rows_become_gaps_not_guesses():
    stream_t = np.arange(0.0, 2.0, 0.01)
    positions = np.zeros((200, 3))
    quats = np.tile([0.0, 0.0, 0.0, 1.0], (200, 1))
    positions[50:90] = np.nan  # 0.4 s occlusion: Motive exports empty cells, read as NaN
    quats[120] = np.nan  # one dropped sample is bridged
    clock = dataset_clock(0.0, 1.99, 20)
    pose = interpolate_pose(stream_t, positions, quats, clock, stream="mocap")
    assert len(pose.gaps) == 1
    assert pose.gaps[0].start_s == pytest.approx(0.5) and pose.gaps[0].end_s == pytest.approx(0.85)
    assert np.isnan(pose.positions[~pose.valid]).all() and np.isnan(pose.quats_xyzw[~pose.valid]).all()
    np.testing.assert_allclose(pose.quats_xyzw[pose.valid], np.tile([0, 0, 0, 1.0], (pose.valid.sum(), 1)))


def test_default_gap_needs_two_samples():
    with pytest.raises(ValueError, match="pass max_gap_s"):
        align_nearest(np.array([0.0]), np.array([0.0]), stream="glove")
