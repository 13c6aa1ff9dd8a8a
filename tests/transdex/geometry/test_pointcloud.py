"""Tests of transdex/geometry/pointcloud.py."""

import numpy as np
import pytest

from transdex.geometry.pointcloud import (
    DepthBackprojector,
    backproject_depth,
    crop_box,
    crop_box_in_frame,
    voxel_downsample,
)
from transdex.geometry.transforms import invert_pose, transform_points

FX, FY, CX, CY, W, H = 600.0, 610.0, 319.5, 241.25, 640, 480


def _plane_depth(normal: np.ndarray, offset_m: float) -> np.ndarray:
    """Depth in mm of the plane n . p = offset seen by the pinhole camera above."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u, dtype=float)], axis=-1)
    z = offset_m / (rays @ normal)
    return np.round(z * 1000).astype(np.uint16)


def test_backprojection_recovers_a_tilted_plane():
    normal = np.array([0.2, -0.3, 1.0])
    normal /= np.linalg.norm(normal)
    points, pixels = backproject_depth(_plane_depth(normal, 0.8), FX, FY, CX, CY, 0.001)
    assert points.dtype == np.float32 and pixels.dtype == np.int64
    assert points.shape == (W * H, 3)
    # Rounding to 1 mm moves a point at most 0.5 mm along its ray, less along the normal.
    assert np.max(np.abs(points @ normal - 0.8)) < 0.0006


def test_principal_point_maps_to_the_optical_axis():
    depth = np.zeros((H, W), dtype=np.uint16)
    depth[100, 200] = 1000
    cx, cy = 200.0, 100.0
    points, pixels = backproject_depth(depth, FX, FY, cx, cy, 0.001)
    np.testing.assert_allclose(points, [[0.0, 0.0, 1.0]])
    assert pixels.tolist() == [100 * W + 200]
    depth[100, 200], depth[130, 260] = 0, 2000
    points, _ = backproject_depth(depth, FX, FY, cx, cy, 0.001)
    # x right, y down: a pixel right of and below the principal point has x > 0, y > 0.
    np.testing.assert_allclose(points, [[60 * 2 / FX, 30 * 2 / FY, 2.0]], rtol=1e-6)


def test_stride_and_pixel_indices_gather_colours():
    rng = np.random.default_rng(0)
    depth = rng.integers(300, 1500, size=(H, W)).astype(np.uint16)
    rgb = rng.integers(0, 255, size=(H, W, 3)).astype(np.uint8)
    full, full_pixels = DepthBackprojector(FX, FY, CX, CY, W, H, stride=1)(depth)
    strided, strided_pixels = DepthBackprojector(FX, FY, CX, CY, W, H, stride=2)(depth)
    assert strided.shape == ((H // 2) * (W // 2), 3)
    np.testing.assert_array_equal(strided, full[strided_pixels])
    rows, cols = np.divmod(strided_pixels, W)
    assert np.all(rows % 2 == 0) and np.all(cols % 2 == 0)
    np.testing.assert_array_equal(rgb.reshape(-1, 3)[strided_pixels], rgb[rows, cols])


def test_the_strided_pixels_alone_give_the_same_points_and_colours():
    # What convert's workers get: image[::3, ::3] of depth and colour (CameraFrame.strided).
    rng = np.random.default_rng(1)
    depth = rng.integers(0, 2500, size=(H, W)).astype(np.uint16)  # some 0 and beyond-range readings
    rgb = rng.integers(0, 255, size=(H, W, 3)).astype(np.uint8)
    project = DepthBackprojector(FX, FY, CX, CY, W, H, stride=3)
    points, pixels = project(depth)
    few_points, few_pixels = project(np.ascontiguousarray(depth[::3, ::3]))
    assert project.strided_shape == (160, 214)
    np.testing.assert_array_equal(few_points, points)
    np.testing.assert_array_equal(rgb[::3, ::3].reshape(-1, 3)[few_pixels], rgb.reshape(-1, 3)[pixels])


def test_depth_limits_and_missing_depth_are_dropped():
    depth = np.array([[0, 50, 500], [1999, 2001, 3000]], dtype=np.uint16)
    points, pixels = backproject_depth(depth, 1.0, 1.0, 0.0, 0.0, 0.001, min_depth_m=0.1, max_depth_m=2.0)
    assert pixels.tolist() == [2, 3]
    np.testing.assert_allclose(points[:, 2], [0.5, 1.999], rtol=1e-6)


def test_backprojector_rejects_wrong_image_size():
    with pytest.raises(ValueError, match="expected \\(480, 640\\) or its stride-1 pixels \\(480, 640\\)"):
        DepthBackprojector(FX, FY, CX, CY, W, H)(np.zeros((10, 10), dtype=np.uint16))


def _pose(angle_rad: float, translation: list[float]) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = translation
    return pose


def test_transform_and_inverse_round_trip():
    points = np.random.default_rng(1).random((100, 3)).astype(np.float32)
    a_from_b = _pose(0.7, [0.1, -0.2, 0.3])
    moved = transform_points(a_from_b, points)
    assert moved.dtype == np.float32
    np.testing.assert_allclose(transform_points(invert_pose(a_from_b), moved), points, atol=1e-6)
    np.testing.assert_allclose(invert_pose(a_from_b) @ a_from_b, np.eye(4), atol=1e-12)


def test_crop_box_is_inclusive_and_uses_xyz_only():
    points = np.array([[0, 0, 0, 9], [1, 1, 1, 9], [1.01, 0, 0, 9], [0.5, -0.1, 0.5, 9]])
    assert crop_box(points, [0, 0, 0], [1, 1, 1]).tolist() == [True, True, False, False]


def test_crop_box_in_a_rotated_frame():
    # The box frame sits at (1, 0, 0), turned 90 degrees about z: its x axis is the base y axis.
    base_from_frame = _pose(np.pi / 2, [1.0, 0.0, 0.0])
    points = np.array([[1.0, 0.5, 0.0], [1.5, 0.0, 0.0], [1.0, -0.5, 0.0]])
    mask = crop_box_in_frame(points, base_from_frame, [0.0, -0.1, -0.1], [1.0, 0.1, 0.1])
    assert mask.tolist() == [True, False, False]


def test_voxel_downsample_averages_every_channel_deterministically():
    points = np.array(
        [[0.01, 0.01, 0.01, 1.0], [0.03, 0.03, 0.03, 3.0], [0.11, 0.0, 0.0, 5.0], [-0.01, 0.0, 0.0, 7.0]],
        dtype=np.float32,
    )
    down = voxel_downsample(points, 0.05)
    assert down.dtype == np.float32
    np.testing.assert_allclose(down, [[-0.01, 0, 0, 7], [0.02, 0.02, 0.02, 2], [0.11, 0, 0, 5]], atol=1e-7)
    shuffled = points[np.random.default_rng(2).permutation(4)]
    np.testing.assert_allclose(voxel_downsample(shuffled, 0.05), down, atol=1e-7)
    assert voxel_downsample(points[:0], 0.05).shape == (0, 4)
