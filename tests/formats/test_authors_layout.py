"""`formats.authors_layout`: the hand-written fixture, a write-then-read round trip, one test per rejected fault."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from formats.authors_layout import (
    FORCE_RANGES_N,
    authors_episode_checksum,
    decode_force_image,
    encode_force_image,
    is_authors_episode,
    read_authors_episode,
)
from formats.errors import FormatError

FIXTURE = Path(__file__).parent / "fixtures" / "authors_ep000"
STEP_N = (FORCE_RANGES_N[:, 1] - FORCE_RANGES_N[:, 0]) / 255.0  # one 8-bit level per channel


@pytest.fixture
def episode_dir(tmp_path: Path) -> Path:
    """A writable copy of the fixture, named like the authors' folders."""
    return Path(shutil.copytree(FIXTURE, tmp_path / "ep000", ignore=shutil.ignore_patterns("*.py")))


def _meta(root: Path) -> dict[str, np.ndarray]:
    with np.load(root / "meta.npz") as npz:
        return {key: npz[key] for key in npz.files}


def _rewrite_meta(root: Path, **changes: np.ndarray | None) -> None:
    meta = _meta(root)
    for key, value in changes.items():
        if value is None:
            del meta[key]
        else:
            meta[key] = value
    np.savez(root / "meta.npz", **meta)


def _write_cloud(path: Path, xyz: np.ndarray, rgb: np.ndarray | None = None) -> None:
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(xyz)
    if rgb is not None:
        cloud.colors = o3d.utility.Vector3dVector(rgb)
    assert o3d.io.write_point_cloud(str(path), cloud, write_ascii=True)


def _write_png(path: Path, pixels: np.ndarray) -> None:
    assert o3d.io.write_image(str(path), o3d.geometry.Image(np.ascontiguousarray(pixels)))


def _message(root: Path) -> str:
    with pytest.raises(FormatError) as caught:
        read_authors_episode(root)
    return str(caught.value)


def test_the_fixture_reads_with_red_points_split_off():
    episode = read_authors_episode(FIXTURE)
    assert episode.num_frames == 3 and episode.frame_names == ("0000", "0001", "0002")
    assert episode.joint_positions.shape == (3, 23) and episode.end_state_pose.shape == (3, 7)
    assert episode.end_target_pose.shape == (3, 6) and episode.success
    for t, name in enumerate(episode.frame_names):
        raw = o3d.io.read_point_cloud(str(FIXTURE / "point_cloud" / f"{name}.pcd"))
        colours = np.asarray(raw.colors)
        red = np.all(colours == [1.0, 0.0, 0.0], axis=1)
        assert red.sum() == 5
        np.testing.assert_allclose(episode.tactile_points[t], np.asarray(raw.points)[red], atol=1e-6)
        np.testing.assert_allclose(episode.global_clouds[t][:, 3:], colours[~red], atol=1e-6)
        assert episode.hand_object_clouds[t].shape == (30, 3)
    assert episode.force_image.shape == (3, 22, 30, 3) and episode.force_image_bits == 8
    assert np.all(np.abs(episode.force_image[2, 3, 2] - [1.5, -2.0, 6.0]) <= STEP_N / 2 + 1e-5)


def test_round_trip_of_a_written_episode(tmp_path: Path):
    rng = np.random.default_rng(1)
    root = tmp_path / "ep007"
    for folder in ("point_cloud", "point_cloud2", "tactile_image"):
        (root / folder).mkdir(parents=True)
    joints = rng.uniform(-1, 1, (2, 7))
    hand = rng.uniform(0, 1, (2, 16))
    np.savez(
        root / "meta.npz",
        timestamp=np.array([5.0, 5.1]),
        robot_arm_joint=joints,
        hand_joint=hand,
        end_state_pose=rng.uniform(-1, 1, (2, 6)),
        end_target_pose=rng.uniform(-1, 1, (2, 6)),
        success=np.array(False),
    )
    forces = rng.uniform(FORCE_RANGES_N[:, 0], FORCE_RANGES_N[:, 1], (2, 22, 30, 3))
    clouds = rng.uniform(-1, 1, (2, 20, 3))
    for t in range(2):
        _write_cloud(root / "point_cloud" / f"{t:04d}.pcd", clouds[t], np.full((20, 3), 0.5))
        _write_cloud(root / "point_cloud2" / f"{t:04d}.pcd", clouds[t, :7])
        _write_png(root / "tactile_image" / f"{t:04d}.png", encode_force_image(forces[t], 16))
    episode = read_authors_episode(root)
    assert is_authors_episode(root) and not episode.success and episode.force_image_bits == 16
    np.testing.assert_array_equal(episode.joint_positions, np.concatenate([joints, hand], axis=1))
    np.testing.assert_allclose(np.stack(episode.global_clouds)[..., :3], clouds, atol=1e-6)
    np.testing.assert_allclose(np.stack(episode.hand_object_clouds), clouds[:, :7], atol=1e-6)
    assert all(points.shape == (0, 3) for points in episode.tactile_points)
    step16 = (FORCE_RANGES_N[:, 1] - FORCE_RANGES_N[:, 0]) / 65535.0
    assert np.all(np.abs(episode.force_image - forces) <= step16 / 2 + 1e-5)


def test_force_encoding_round_trips_within_half_a_level():
    forces = np.array([[-15.0, 15.0, 0.0], [0.0, 0.0, 12.5], [3.3, -7.1, 24.9]])
    assert encode_force_image(forces, 8).tolist()[0] == [0, 255, 0]
    assert np.all(np.abs(decode_force_image(encode_force_image(forces, 8), 8) - forces) <= STEP_N / 2 + 1e-6)


def test_checksum_changes_with_any_frame_file(episode_dir: Path):
    before = authors_episode_checksum(episode_dir)
    assert before == authors_episode_checksum(FIXTURE), (
        "the checksum covers content and names, not the location"
    )
    _write_png(episode_dir / "tactile_image" / "0001.png", np.zeros((22, 30, 3), np.uint8))
    assert authors_episode_checksum(episode_dir) != before


def test_rejects_a_folder_without_meta(tmp_path: Path):
    assert not is_authors_episode(tmp_path)
    assert _message(tmp_path) == (
        f"{tmp_path.name}: no meta.npz, expected an authors' episode folder "
        "(meta.npz, point_cloud/, point_cloud2/, tactile_image/)"
    )


def test_rejects_a_missing_meta_key(episode_dir: Path):
    _rewrite_meta(episode_dir, end_target_pose=None)
    assert _message(episode_dir) == (
        "meta.npz: end_target_pose: missing, expected keys timestamp, robot_arm_joint, "
        "end_state_pose, end_target_pose"
    )


def test_rejects_a_pose_of_the_wrong_shape(episode_dir: Path):
    _rewrite_meta(episode_dir, end_state_pose=np.zeros((3, 5)))
    assert _message(episode_dir) == (
        "meta.npz: end_state_pose: shape (3, 5), expected (3, 6) position + rotation "
        "vector or (3, 7) position + quaternion xyzw"
    )


def test_rejects_arm_joints_without_hand_joints(episode_dir: Path):
    _rewrite_meta(episode_dir, robot_arm_joint=np.zeros((3, 7)))
    assert _message(episode_dir) == (
        "meta.npz: robot_arm_joint: shape (3, 7) holds the arm joints only and there is no "
        "'hand_joint' key, expected (3, 23) arm + hand joints, or a (3, 16) 'hand_joint' key"
    )


def test_rejects_a_quaternion_that_is_not_unit(episode_dir: Path):
    pose = _meta(episode_dir)["end_state_pose"].copy()
    pose[1, 3:] *= 2
    _rewrite_meta(episode_dir, end_state_pose=pose)
    assert _message(episode_dir) == "meta.npz: end_state_pose[1]: quaternion norm 2, expected 1 within 0.001"


def test_rejects_nan(episode_dir: Path):
    joints = _meta(episode_dir)["robot_arm_joint"].copy()
    joints[1, 3] = np.nan
    _rewrite_meta(episode_dir, robot_arm_joint=joints)
    assert (
        _message(episode_dir)
        == "meta.npz: robot_arm_joint: non-finite value nan at index (1, 3), expected finite values"
    )


def test_rejects_timestamps_out_of_order(episode_dir: Path):
    _rewrite_meta(episode_dir, timestamp=np.array([0.0, 0.2, 0.1]))
    assert _message(episode_dir) == "meta.npz: timestamp[2]: 0.1 after 0.2, expected increasing time"


def test_rejects_pickled_arrays(episode_dir: Path):
    _rewrite_meta(episode_dir, timestamp=np.array([{"t": 0}, {"t": 1}, {"t": 2}], dtype=object))
    assert _message(episode_dir) == (
        "meta.npz: cannot be read (Object arrays cannot be loaded when allow_pickle=False), "
        "expected a numpy .npz archive without pickled objects"
    )


def test_rejects_a_frame_count_mismatch(episode_dir: Path):
    (episode_dir / "point_cloud2" / "0002.pcd").unlink()
    assert (
        _message(episode_dir) == "ep000: point_cloud2/: 2 .pcd files, expected 3, one per meta.npz timestamp"
    )


def test_rejects_frame_numbers_that_differ_between_folders(episode_dir: Path):
    (episode_dir / "tactile_image" / "0002.png").rename(episode_dir / "tactile_image" / "0003.png")
    assert _message(episode_dir) == (
        "ep000: tactile_image/0003.png: frame 3, expected frame 2 as in point_cloud/ "
        "(the same frame numbers in every folder)"
    )


def test_rejects_an_unreadable_pcd(episode_dir: Path):
    (episode_dir / "point_cloud" / "0001.pcd").write_text("not a point cloud\n")
    assert _message(episode_dir) == (
        "ep000: point_cloud/0001.pcd: cannot be read as a PCD file, expected a PCD point cloud (open3d)"
    )


def test_rejects_an_empty_pcd(episode_dir: Path):
    (episode_dir / "point_cloud2" / "0000.pcd").write_text(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 0\nDATA ascii\n"
    )
    assert _message(episode_dir) == "ep000: point_cloud2/0000.pcd: no points, expected a non-empty cloud"


def test_rejects_a_global_cloud_without_colours(episode_dir: Path):
    _write_cloud(episode_dir / "point_cloud" / "0002.pcd", np.zeros((4, 3)))
    assert _message(episode_dir) == (
        "ep000: point_cloud/0002.pcd: no colours, expected xyz + rgb (the tactile points coloured pure red)"
    )


def test_rejects_a_png_of_the_wrong_size(episode_dir: Path):
    _write_png(episode_dir / "tactile_image" / "0001.png", np.zeros((22, 31, 3), np.uint8))
    assert _message(episode_dir) == (
        "ep000: tactile_image/0001.png: shape (22, 31, 3), expected (22, 30, 3) (rows, columns, Fx Fy Fz)"
    )


def test_rejects_mixed_png_depths(episode_dir: Path):
    _write_png(episode_dir / "tactile_image" / "0002.png", np.zeros((22, 30, 3), np.uint16))
    assert (
        _message(episode_dir)
        == "ep000: tactile_image/0002.png: 16-bit, expected 8-bit as tactile_image/0000.png"
    )


@pytest.mark.parametrize("shape", ["column", "row"])
def test_accepts_a_timestamp_the_authors_loader_flattens(episode_dir: Path, shape: str):
    timestamp = _meta(episode_dir)["timestamp"]
    _rewrite_meta(episode_dir, timestamp=timestamp[:, None] if shape == "column" else timestamp[None, :])
    np.testing.assert_array_equal(read_authors_episode(episode_dir).timestamp_s, timestamp)


def test_rejects_a_timestamp_of_two_long_axes(episode_dir: Path):
    timestamp = _meta(episode_dir)["timestamp"]
    _rewrite_meta(episode_dir, timestamp=np.stack([timestamp, timestamp], axis=1))
    assert _message(episode_dir) == (
        f"meta.npz: timestamp: shape ({len(timestamp)}, 2), "
        "expected (T,), (T, 1) or (1, T) with T >= 1, seconds"
    )
