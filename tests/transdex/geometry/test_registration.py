"""Tests of transdex/geometry/registration.py."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transdex.geometry.registration import register_icp
from transdex.geometry.transforms import transform_points


def _table_scene(rng: np.random.Generator) -> np.ndarray:
    """(N, 3) surface samples of a table plane, a box and a sphere, metres."""
    table = np.column_stack([rng.uniform(-0.3, 0.3, 6000), rng.uniform(-0.3, 0.3, 6000), np.zeros(6000)])
    box = rng.uniform(-1, 1, size=(3000, 3))
    face = rng.integers(0, 3, 3000)
    box[np.arange(3000), face] = np.sign(box[np.arange(3000), face])
    box = box * [0.05, 0.08, 0.06] + [0.1, -0.05, 0.06]
    sphere = rng.normal(size=(3000, 3))
    sphere = sphere / np.linalg.norm(sphere, axis=1, keepdims=True) * 0.05 + [-0.12, 0.1, 0.05]
    return np.concatenate([table, box, sphere]).astype(np.float32)


def _small_motion(rng: np.random.Generator) -> np.ndarray:
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(np.deg2rad(3.0) * axis / np.linalg.norm(axis)).as_matrix()
    pose[:3, 3] = 0.02 * direction / np.linalg.norm(direction)
    return pose


@pytest.mark.parametrize("point_to_plane", [True, False])
@pytest.mark.parametrize("seed", [0, 1])
def test_icp_recovers_a_small_rigid_motion(seed: int, point_to_plane: bool):
    rng = np.random.default_rng(seed)
    target = _table_scene(rng)
    target_from_source = _small_motion(rng)
    source = transform_points(np.linalg.inv(target_from_source), target)
    result = register_icp(
        source,
        target,
        max_correspondence_m=0.05,
        max_iterations=100,
        voxel_m=None,
        point_to_plane=point_to_plane,
    )
    assert result.converged and result.fitness > 0.95
    error = np.linalg.inv(target_from_source) @ result.target_from_source
    assert np.linalg.norm(error[:3, 3]) < 0.001
    assert np.rad2deg(Rotation.from_matrix(error[:3, :3]).magnitude()) < 0.1


def test_icp_with_downsampling_stays_close():
    rng = np.random.default_rng(2)
    target = _table_scene(rng)
    target_from_source = _small_motion(rng)
    source = transform_points(np.linalg.inv(target_from_source), _table_scene(rng))
    result = register_icp(source, target, max_correspondence_m=0.05, max_iterations=50, voxel_m=0.01)
    error = np.linalg.inv(target_from_source) @ result.target_from_source
    assert result.converged and np.linalg.norm(error[:3, 3]) < 0.003


def test_icp_degenerate_input_returns_init_unconverged():
    init = np.eye(4)
    init[0, 3] = 0.1
    few = np.random.default_rng(3).random((5, 3))
    for source, target in [(few, few), (np.zeros((0, 3)), few), (np.full((100, 3), np.nan), few)]:
        result = register_icp(
            source, target, init=init, max_correspondence_m=0.05, max_iterations=10, voxel_m=None
        )
        assert not result.converged and result.fitness == 0.0
        np.testing.assert_array_equal(result.target_from_source, init)


def test_icp_without_overlap_is_not_converged():
    rng = np.random.default_rng(4)
    target = _table_scene(rng)
    result = register_icp(target + [5.0, 0, 0], target, max_correspondence_m=0.02, max_iterations=10)
    assert not result.converged
