"""transdex/geometry/kinematics.py and transforms.py: FK against pybullet, the 6-D pose, quaternions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
import pytest

from formats.rig import load_default_rig
from transdex.geometry.transforms import (
    matrix_from_pose6,
    matrix_from_quat,
    matrix_from_rotvec,
    pose6_from_matrix,
    quat_from_matrix,
    quat_multiply,
    quat_slerp,
    rotation_angle_between,
    rotvec_from_matrix,
    tilt_from_vertical,
)
from transdex.robot import RobotModel


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.from_rig(load_default_rig())


def random_q(model: RobotModel, frames: int, seed: int) -> np.ndarray:
    rig = model.rig
    return np.random.default_rng(seed).uniform(
        rig.joint_lower, rig.joint_upper, (frames, len(rig.joint_names))
    )


def test_link_poses_match_pybullet(model: RobotModel, tmp_path: Path) -> None:
    path = model.write_combined_urdf(tmp_path)
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        infos = [
            pybullet.getJointInfo(body, i, physicsClientId=client)
            for i in range(pybullet.getNumJoints(body, physicsClientId=client))
        ]
        joint_index = {info[1].decode(): info[0] for info in infos}
        link_index = {info[12].decode(): info[0] for info in infos}
        assert set(link_index) == set(model.link_names[1:])
        q = random_q(model, 50, seed=0)
        poses = model.link_poses(q)
        position_error, rotation_error = 0.0, 0.0
        for frame in range(len(q)):
            for column, name in enumerate(model.rig.joint_names):
                pybullet.resetJointState(body, joint_index[name], q[frame, column], physicsClientId=client)
            for name, index in link_index.items():
                state = pybullet.getLinkState(
                    body, index, computeForwardKinematics=True, physicsClientId=client
                )
                ours = poses[frame, model.link_names.index(name)]
                position_error = max(position_error, float(np.abs(np.array(state[4]) - ours[:3, 3]).max()))
                rotation_error = max(
                    rotation_error, float(rotation_angle_between(matrix_from_quat(state[5]), ours[:3, :3]))
                )
    finally:
        pybullet.disconnect(client)
    assert position_error < 1e-6
    assert rotation_error < 1e-6


def test_link_pose_and_batch_agree(model: RobotModel) -> None:
    q = random_q(model, 4, seed=1)
    all_poses = model.link_poses(q)
    for frame in range(4):
        np.testing.assert_array_equal(model.link_poses(q[frame : frame + 1])[0], all_poses[frame])
    np.testing.assert_array_equal(model.link_pose(q, "palm"), all_poses[:, model.link_names.index("palm")])


def test_mount_joins_palm_to_flange(model: RobotModel) -> None:
    q = random_q(model, 3, seed=2)
    tip = model.link_pose(q, "lbr_iiwa_link_7")
    palm = model.link_pose(q, "palm")
    np.testing.assert_allclose(
        np.linalg.inv(tip) @ palm,
        np.broadcast_to(model.rig.hand.arm_tip_from_hand.matrix(), (3, 4, 4)),
        atol=1e-12,
    )


def test_ee_pose6_round_trip(model: RobotModel) -> None:
    q = random_q(model, 20, seed=3)
    pose6 = model.ee_pose6(q)
    assert pose6.shape == (20, 6)
    np.testing.assert_allclose(
        matrix_from_pose6(pose6, model.rig.ee_reference), model.link_pose(q, "palm"), atol=1e-12
    )


def test_pose6_is_zero_rotation_at_the_reference() -> None:
    reference = load_default_rig().ee_reference
    pose = np.eye(4)
    pose[:3, :3] = reference
    pose[:3, 3] = [0.6, 0.0, 0.1]
    np.testing.assert_allclose(pose6_from_matrix(pose, reference), [0.6, 0.0, 0.1, 0.0, 0.0, 0.0], atol=1e-12)


def test_rotation_conversions_round_trip() -> None:
    rng = np.random.default_rng(4)
    quat = rng.normal(size=(200, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    matrix = matrix_from_quat(quat)
    np.testing.assert_allclose(np.abs(np.sum(quat_from_matrix(matrix) * quat, axis=-1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_from_rotvec(rotvec_from_matrix(matrix)), matrix, atol=1e-12)
    np.testing.assert_allclose(
        matrix_from_quat(quat_multiply(quat[:100], quat[100:])), matrix[:100] @ matrix[100:], atol=1e-12
    )
    np.testing.assert_allclose(matrix_from_rotvec(np.zeros(3)), np.eye(3))


def test_slerp_halfway_is_half_the_angle() -> None:
    a = np.array([0.0, 0.0, 0.0, 1.0])
    b = np.array([0.0, 0.0, np.sin(0.5), np.cos(0.5)])  # 1 rad about z
    middle = quat_slerp(a, b, 0.5)
    np.testing.assert_allclose(rotvec_from_matrix(matrix_from_quat(middle)), [0.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(quat_slerp(a, b, np.array([0.0, 1.0])), [a, b], atol=1e-12)


def test_tilt_from_vertical_ignores_yaw_and_reads_the_z_axis() -> None:
    yawed = matrix_from_rotvec([0.0, 0.0, 2.0])
    assert tilt_from_vertical(yawed) == pytest.approx(0.0, abs=1e-7)
    tipped = np.eye(4)
    tipped[:3, :3] = yawed @ matrix_from_rotvec([0.7, 0.0, 0.0])
    assert tilt_from_vertical(tipped) == pytest.approx(0.7)
    assert tilt_from_vertical(matrix_from_rotvec([np.pi, 0.0, 0.0])) == pytest.approx(np.pi)


def test_combined_urdf_is_deterministic_with_absolute_meshes(model: RobotModel, tmp_path: Path) -> None:
    first = model.write_combined_urdf(tmp_path / "a").read_bytes()
    second = RobotModel.from_rig(load_default_rig()).write_combined_urdf(tmp_path / "b").read_bytes()
    assert first == second
    text = first.decode()
    assert 'filename="meshes/' not in text and "/kuka_iiwa/meshes/link_7.stl" in text
    assert '<joint name="hand_mount" type="fixed">' in text
