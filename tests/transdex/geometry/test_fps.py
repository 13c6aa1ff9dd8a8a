"""Tests of transdex/geometry/fps.py."""

import fpsample
import numpy as np
import pytest

from transdex.geometry.fps import farthest_point_sample


def _cube_with_interior(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32)
    interior = rng.uniform(-0.5, 0.5, size=(500, 3)).astype(np.float32)
    points = np.concatenate([interior[:250], corners, interior[250:]])
    return points, np.arange(250, 258)


def test_fps_picks_the_cube_corners():
    points, corner_indices = _cube_with_interior(np.random.default_rng(0))
    # The seed may be interior (see fps.py on fpsample's seed), so 9 samples must hold all 8 corners.
    indices = farthest_point_sample(points, 9, start_index=0)
    assert set(corner_indices) <= set(indices.tolist())


def test_fps_is_exact_fps_from_its_first_sample():
    points = np.random.default_rng(1).random((20_000, 3)).astype(np.float32)
    indices = farthest_point_sample(points, 256, start_index=3)
    exact = fpsample.fps_sampling(points, 256, start_idx=int(indices[0])).astype(np.int64)
    np.testing.assert_array_equal(indices, exact)
    assert indices.dtype == np.int64 and len(set(indices.tolist())) == 256


def test_fps_is_deterministic_and_uses_xyz_only():
    rng = np.random.default_rng(2)
    xyz = rng.random((5_000, 3)).astype(np.float32)
    with_rgb = np.concatenate([xyz, rng.random((5_000, 3)).astype(np.float32)], axis=1)
    first = farthest_point_sample(with_rgb, 128, start_index=7)
    assert farthest_point_sample(with_rgb, 128, start_index=7).tobytes() == first.tobytes()
    assert farthest_point_sample(xyz, 128, start_index=7).tobytes() == first.tobytes()


def test_fps_pads_short_clouds_by_repeating_real_points():
    points = np.random.default_rng(3).random((5, 3)).astype(np.float32)
    indices = farthest_point_sample(points, 12)
    assert indices.shape == (12,)
    assert sorted(indices[:5].tolist()) == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(indices[5:10], indices[:5])


def test_fps_of_one_point_and_of_no_point():
    np.testing.assert_array_equal(farthest_point_sample(np.ones((1, 3)), 4), np.zeros(4, dtype=np.int64))
    empty = farthest_point_sample(np.zeros((0, 3), dtype=np.float32), 4)
    assert empty.shape == (0,) and empty.dtype == np.int64


def test_fps_rejects_bad_arguments():
    points = np.zeros((10, 3), dtype=np.float32)
    with pytest.raises(ValueError, match="n=0"):
        farthest_point_sample(points, 0)
    with pytest.raises(ValueError, match="start_index=10"):
        farthest_point_sample(points, 4, start_index=10)
