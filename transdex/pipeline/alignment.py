"""Time alignment of recorded streams onto the dataset clock, with gaps reported, never filled.

Every stream arrives with its own timestamps, already in session seconds (device clock plus the
manifest's clock offset, applied by the caller). The dataset clock is a regular grid at ``fps``.
Rules per stream type (docs/pipeline.md):

- images, tactile, glove: nearest sample (``align_nearest``); a frame is invalid when that sample
  is farther than ``max_gap_s``.
- joint positions, commands: linear between the bracketing samples (``interpolate_linear``);
  invalid when either neighbour is farther than ``max_gap_s`` or missing (no extrapolation).
- mocap poses: positions linear, rotations slerp (``interpolate_pose``); rows with NaN (occlusion)
  are missing samples.

In all three, rows with non-finite values are missing samples. Invalid frames are reported as
merged ``Gap`` intervals per stream; interpolated values there are NaN.
``max_gap_s=None`` means 1.5 median sample periods of the stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

# 1.5 periods: timestamp jitter of half a period passes, and nearest alignment bridges one dropped
# sample (every frame stays within one period of a sample); longer holes become gaps.
DEFAULT_GAP_PERIODS = 1.5
# Quaternions closer than this (|dot|) are lerped and renormalised: slerp's sin(theta) -> 0.
_SLERP_LERP_DOT = 0.9995


@dataclass(frozen=True)
class Gap:
    """A maximal run of invalid dataset frames of one stream, closed interval of frame times."""

    start_s: float  # time of the first invalid frame, session seconds
    end_s: float  # time of the last invalid frame, session seconds
    stream: str  # stream name, e.g. "camera/wrist", "mocap"


@dataclass(frozen=True)
class AlignedIndex:
    """Nearest-sample alignment of one stream onto the clock."""

    indices: npt.NDArray[np.int64]  # (T,) nearest sample of each frame; set even where invalid
    valid: npt.NDArray[np.bool_]  # (T,) nearest sample within max_gap_s
    gaps: list[Gap]


@dataclass(frozen=True)
class AlignedValues:
    """Linearly interpolated values of one stream on the clock."""

    values: npt.NDArray[np.floating]  # (T, D), NaN where invalid
    valid: npt.NDArray[np.bool_]  # (T,)
    gaps: list[Gap]


@dataclass(frozen=True)
class AlignedPose:
    """Interpolated rigid poses of one stream on the clock."""

    positions: npt.NDArray[np.floating]  # (T, 3), NaN where invalid
    quats_xyzw: npt.NDArray[np.floating]  # (T, 4) unit, scalar last, NaN where invalid
    valid: npt.NDArray[np.bool_]  # (T,)
    gaps: list[Gap]


def dataset_clock(start_s: float, end_s: float, fps: float) -> npt.NDArray[np.float64]:
    """(T,) float64 frame times start_s + k / fps, k = 0.. while <= end_s (end included if on grid).

    Times are computed from k, not accumulated, so frame 10 000 is as exact as frame 1.
    """
    if fps <= 0:
        raise ValueError(f"dataset_clock: fps={fps}, expected > 0")
    if end_s < start_s:
        raise ValueError(f"dataset_clock: end_s={end_s} before start_s={start_s}")
    # 1e-9 frames of slack so that an end exactly on the grid survives float rounding.
    count = int(np.floor((end_s - start_s) * fps + 1e-9)) + 1
    return start_s + np.arange(count, dtype=np.float64) / fps


def find_gaps(valid: npt.NDArray[np.bool_], clock_t: npt.NDArray[np.float64], stream: str) -> list[Gap]:
    """Merged runs of False in the (T,) ``valid`` mask, as ``Gap`` intervals of ``clock_t`` times."""
    invalid = np.concatenate([[False], ~valid, [False]])
    edges = np.flatnonzero(np.diff(invalid.astype(np.int8)))
    starts, stops = edges[0::2], edges[1::2] - 1
    return [Gap(float(clock_t[a]), float(clock_t[b]), stream) for a, b in zip(starts, stops, strict=True)]


def _resolve_max_gap(stream_t: npt.NDArray[np.float64], max_gap_s: float | None, stream: str) -> float:
    """``max_gap_s``, or 1.5 median periods of the (N,) sorted sample times."""
    if max_gap_s is not None:
        return float(max_gap_s)
    if stream_t.size < 2:
        raise ValueError(f"{stream}: {stream_t.size} sample(s) cannot give a sample period, pass max_gap_s")
    return DEFAULT_GAP_PERIODS * float(np.median(np.diff(stream_t)))


def _neighbours(
    stream_t: npt.NDArray[np.float64], clock_t: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """(T,) indices of the last sample <= t and the first sample > t, clipped to [0, N-1]."""
    right = np.searchsorted(stream_t, clock_t, side="right")
    return np.clip(right - 1, 0, stream_t.size - 1), np.clip(right, 0, stream_t.size - 1)


def align_nearest(
    stream_t: npt.NDArray[np.floating],
    clock_t: npt.NDArray[np.floating],
    max_gap_s: float | None = None,
    *,
    stream: str,
) -> AlignedIndex:
    """Nearest sample of a stream for each dataset frame (images, tactile, glove).

    Args:
        stream_t: (N,) increasing sample times, session seconds.
        clock_t: (T,) dataset frame times, session seconds (``dataset_clock``).
        max_gap_s: a frame is invalid when its nearest sample is farther; None: 1.5 periods.
        stream: stream name carried into the gaps.
    Ties go to the earlier sample. With N == 0 every frame is invalid and indices are 0.
    """
    stream_t = np.asarray(stream_t, dtype=np.float64)
    clock_t = np.asarray(clock_t, dtype=np.float64)
    if stream_t.size == 0:
        valid = np.zeros(clock_t.size, dtype=bool)
        return AlignedIndex(np.zeros(clock_t.size, dtype=np.int64), valid, find_gaps(valid, clock_t, stream))
    gap = _resolve_max_gap(stream_t, max_gap_s, stream)
    left, right = _neighbours(stream_t, clock_t)
    left_distance = np.abs(clock_t - stream_t[left])
    right_distance = np.abs(stream_t[right] - clock_t)
    indices = np.where(right_distance < left_distance, right, left).astype(np.int64)
    valid = np.minimum(left_distance, right_distance) <= gap
    return AlignedIndex(indices, valid, find_gaps(valid, clock_t, stream))


def _bracket(
    stream_t: npt.NDArray[np.float64], clock_t: npt.NDArray[np.float64], gap: float
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Left and right samples, weight of the right one, and validity, for interpolation at clock_t."""
    left, right = _neighbours(stream_t, clock_t)
    t_left, t_right = stream_t[left], stream_t[right]
    exact = t_left == clock_t
    inside = (t_left <= clock_t) & (t_right > clock_t)
    close = (clock_t - t_left <= gap) & (t_right - clock_t <= gap)
    valid = exact | (inside & close)
    span = np.where(t_right > t_left, t_right - t_left, 1.0)
    weight = np.where(exact | ~inside, 0.0, (clock_t - t_left) / span)
    return left, right, weight, valid


def _interpolation_weights(
    stream_t: npt.NDArray[np.float64], clock_t: npt.NDArray[np.float64], max_gap_s: float | None, stream: str
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """``_bracket`` of the present samples; a stream without any leaves every frame invalid."""
    if stream_t.size == 0:
        none = np.zeros(clock_t.size, dtype=np.int64)
        return none, none, np.zeros(clock_t.size), np.zeros(clock_t.size, dtype=bool)
    return _bracket(stream_t, clock_t, _resolve_max_gap(stream_t, max_gap_s, stream))


def interpolate_linear(
    stream_t: npt.NDArray[np.floating],
    values: npt.NDArray[np.floating],
    clock_t: npt.NDArray[np.floating],
    max_gap_s: float | None = None,
    *,
    stream: str,
) -> AlignedValues:
    """Values of a stream linearly interpolated at each dataset frame (joint positions, commands).

    Args:
        stream_t: (N,) increasing sample times, session seconds.
        values: (N, D) float samples; rows with a non-finite entry are missing samples.
        clock_t: (T,) dataset frame times, session seconds.
        max_gap_s: a frame is invalid when either bracketing sample is farther (or absent: no
            extrapolation); a frame exactly on a sample is valid. None: 1.5 periods of the
            finite samples.
    Returns values (T, D) in the dtype of ``values`` (float64 arithmetic), NaN where invalid.
    """
    values = np.asarray(values)
    out_dtype = values.dtype if np.issubdtype(values.dtype, np.floating) else np.float64
    finite = np.all(np.isfinite(values), axis=1)
    stream_t = np.asarray(stream_t, dtype=np.float64)[finite]
    samples = values[finite].astype(np.float64)
    clock_t = np.asarray(clock_t, dtype=np.float64)
    out = np.full((clock_t.size, values.shape[1]), np.nan, dtype=out_dtype)
    left, right, weight, valid = _interpolation_weights(stream_t, clock_t, max_gap_s, stream)
    if valid.any():
        blended = samples[left] + weight[:, None] * (samples[right] - samples[left])
        out[valid] = blended[valid]
    return AlignedValues(out, valid, find_gaps(valid, clock_t, stream))


def slerp(
    q0: npt.NDArray[np.float64], q1: npt.NDArray[np.float64], weight: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """(T, 4) spherical interpolation of unit quaternions (T, 4) at weights (T,) in [0, 1], shortest arc."""
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    near = dot > _SLERP_LERP_DOT
    sin_theta = np.where(near, 1.0, np.sin(theta))
    w0 = np.where(near, 1.0 - weight, np.sin((1.0 - weight) * theta) / sin_theta)
    w1 = np.where(near, weight, np.sin(weight * theta) / sin_theta)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def interpolate_pose(
    stream_t: npt.NDArray[np.floating],
    positions: npt.NDArray[np.floating],
    quats_xyzw: npt.NDArray[np.floating],
    clock_t: npt.NDArray[np.floating],
    max_gap_s: float | None = None,
    *,
    stream: str,
) -> AlignedPose:
    """Rigid-body poses (mocap) at each dataset frame: positions linear, rotations slerp.

    Args:
        stream_t: (N,) increasing sample times, session seconds.
        positions: (N, 3) float, metres, in the stream's frame.
        quats_xyzw: (N, 4) float, scalar last (Motive order), need not be normalised.
        clock_t: (T,) dataset frame times, session seconds.
        max_gap_s: as ``interpolate_linear``; a row with any NaN (occluded body) is a missing sample,
            so an occlusion longer than the tolerance becomes a gap, never a guess.
    Returns positions and quaternions in the input dtype, NaN where invalid.
    """
    positions = np.asarray(positions)
    quats_xyzw = np.asarray(quats_xyzw)
    out_dtype = positions.dtype if np.issubdtype(positions.dtype, np.floating) else np.float64
    norms = np.linalg.norm(quats_xyzw, axis=1)
    present = np.all(np.isfinite(positions), axis=1) & np.all(np.isfinite(quats_xyzw), axis=1) & (norms > 0)
    stream_t = np.asarray(stream_t, dtype=np.float64)[present]
    sample_positions = positions[present].astype(np.float64)
    sample_quats = quats_xyzw[present].astype(np.float64) / norms[present, None]
    clock_t = np.asarray(clock_t, dtype=np.float64)
    out_positions = np.full((clock_t.size, 3), np.nan, dtype=out_dtype)
    out_quats = np.full((clock_t.size, 4), np.nan, dtype=out_dtype)
    left, right, weight, valid = _interpolation_weights(stream_t, clock_t, max_gap_s, stream)
    if valid.any():
        blended = sample_positions[left] + weight[:, None] * (
            sample_positions[right] - sample_positions[left]
        )
        out_positions[valid] = blended[valid]
        out_quats[valid] = slerp(sample_quats[left], sample_quats[right], weight)[valid]
    return AlignedPose(out_positions, out_quats, valid, find_gaps(valid, clock_t, stream))
