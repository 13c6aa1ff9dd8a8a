"""Farthest point sampling (FPS) of a point cloud to a fixed number of points.

The global cloud P_g is brought to a fixed size p by FPS (paper, Method, "Point Cloud Processing").
We use fpsample's bucket FPS on a k-d line tree ("QuickFPS"): an exact FPS, measured at 19-24 ms
for 100k -> 1024 points against 140-230 ms for open3d and 2.6 s for a plain numpy loop on 2 cores
(``benchmarks/clouds.py``).

Seed semantics. fpsample 1.0.2 builds its k-d tree by reordering its copy of the points and only then
reads ``points[start_idx]`` (``src/wrapper.hpp``, ``kdline_sample``), so the first sample is *not*
``points[start_index]`` but a fixed, input-dependent point. ``start_index`` therefore selects the
seed deterministically (same cloud, same ``start_index`` -> same indices, byte for byte) without
naming it; the seed actually used is ``indices[0]``. Everything after the seed is exact FPS from it.

Padding. When the cloud has fewer than ``n`` points, the sampled indices are repeated cyclically
(every real point once, then again from the first sample). DP3 zero-pads instead; a zero row is a
fake point at the frame origin (the robot base) that a max-pooled encoder cannot tell from a real
one, while a repeated point changes neither the cloud's extent nor a max-pool. ``tactile_points``
keep their own zero-padding plus ``tactile_points_mask``; that is a different array.
"""

from __future__ import annotations

import math

import fpsample
import numpy as np
import numpy.typing as npt

# k-d line tree height for 2**17 points and more; fpsample's notes suggest 5-7 for medium and 9 for
# large clouds, and on 100k points h=7 measured fastest (20 ms vs 25 ms for h=5 and h=9).
_MAX_TREE_HEIGHT = 7
# Below 2**_SMALL_LOG2 points a shallower tree is faster; this keeps h = log2(N) - 10 within [1, 7].
_SMALL_LOG2 = 10


def _tree_height(n_points: int) -> int:
    """k-d line tree height for a cloud of ``n_points`` (fpsample needs 2**h <= n_points)."""
    height = int(math.log2(n_points)) - _SMALL_LOG2
    return max(1, min(_MAX_TREE_HEIGHT, height))


def farthest_point_sample(
    points: npt.NDArray[np.floating], n: int, *, start_index: int = 0
) -> npt.NDArray[np.int64]:
    """Indices of ``n`` points spread over the cloud by farthest point sampling on xyz.

    Args:
        points: (N, C) float, C >= 3; columns 0-2 are xyz (any frame, any unit), the rest (rgb) is
            ignored by the sampling.
        n: number of indices wanted, n >= 1.
        start_index: seed selector in [0, N); see the module docstring: deterministic, but the
            first sample is ``indices[0]``, not necessarily ``start_index``.

    Returns:
        (n,) int64 indices into ``points``. N >= n: distinct indices, exact FPS order. 0 < N < n:
        every point once in FPS order, then repeated cyclically up to n. N == 0: an empty (0,)
        array (there is nothing to repeat); the caller decides whether the frame is usable.
    """
    if n < 1:
        raise ValueError(f"farthest_point_sample: n={n}, expected n >= 1")
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"farthest_point_sample: points shape {points.shape}, expected (N, C>=3)")
    n_points = points.shape[0]
    if n_points == 0:
        return np.zeros(0, dtype=np.int64)
    if not 0 <= start_index < n_points:
        raise ValueError(f"farthest_point_sample: start_index={start_index}, expected in [0, {n_points})")
    if n_points == 1:
        return np.zeros(n, dtype=np.int64)
    xyz = np.ascontiguousarray(points[:, :3], dtype=np.float32)
    n_taken = min(n, n_points)
    indices = fpsample.bucket_fps_kdline_sampling(
        xyz, n_taken, h=_tree_height(n_points), start_idx=int(start_index)
    ).astype(np.int64)
    if n_taken < n:
        indices = np.resize(indices, n)
    return indices


def farthest_point_sample_open3d(points: npt.NDArray[np.floating], n: int) -> npt.NDArray[np.float32]:
    """FPS with open3d's ``farthest_point_down_sample``: (N, 3) or (N, 6) xyz[+rgb] -> (min(n, N), C).

    5-10x slower than ``farthest_point_sample``; kept as the straightforward baseline the conversion
    benchmark measures against.
    """
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[:, :3].astype(np.float64)))
    if points.shape[1] == 6:
        cloud.colors = o3d.utility.Vector3dVector(points[:, 3:6].astype(np.float64))
    sampled = cloud.farthest_point_down_sample(min(n, points.shape[0]))
    xyz = np.asarray(sampled.points, dtype=np.float32)
    if points.shape[1] == 6:
        return np.concatenate([xyz, np.asarray(sampled.colors, dtype=np.float32)], axis=1)
    return xyz
