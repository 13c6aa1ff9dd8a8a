"""transdex/robot/hand.py: the generated hand is deterministic, named as the rig says, and stable in pybullet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet

from formats.rig import load_default_rig
from transdex.robot import HAND_JOINT_NAMES, hand_urdf
from transdex.robot.hand import capsule_inertia
from transdex.robot.urdf import parse_urdf


def generated(tmp_path: Path) -> Path:
    rig = load_default_rig()
    path = tmp_path / "hand.urdf"
    path.write_text(
        hand_urdf(rig.hand.generator, {n: (lo, hi) for n, lo, hi in rig.joints}), encoding="utf-8"
    )
    return path


def test_same_dimensions_give_identical_bytes() -> None:
    rig = load_default_rig()
    limits = {n: (lo, hi) for n, lo, hi in rig.joints}
    assert (
        hand_urdf(rig.hand.generator, limits).encode()
        == hand_urdf(load_default_rig().hand.generator, dict(limits)).encode()
    )


def test_hand_joints_are_the_rigs_hand_joints(tmp_path: Path) -> None:
    rig = load_default_rig()
    model = parse_urdf(generated(tmp_path).read_text(encoding="utf-8"), "hand.urdf")
    revolute = [j for j in model.joints if j.kind == "revolute"]
    assert tuple(j.name for j in revolute) == HAND_JOINT_NAMES == rig.hand_action_joints
    limits = {n: (lo, hi) for n, lo, hi in rig.joints}
    assert all((j.lower, j.upper) == limits[j.name] for j in revolute)
    assert model.root == "palm"


def test_capsule_inertia_matches_a_long_thin_rod() -> None:
    mass, across, along = capsule_inertia(radius=1e-4, length=1.0, density=1000.0)
    np.testing.assert_allclose(across, mass / 12.0, rtol=1e-3)
    assert along < 1e-6 * across


def test_pybullet_loads_it_and_it_holds_position(tmp_path: Path) -> None:
    client = pybullet.connect(pybullet.DIRECT)
    try:
        pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
        body = pybullet.loadURDF(str(generated(tmp_path)), useFixedBase=True, physicsClientId=client)
        count = pybullet.getNumJoints(body, physicsClientId=client)
        infos = [pybullet.getJointInfo(body, i, physicsClientId=client) for i in range(count)]
        revolute = [info[0] for info in infos if info[2] == pybullet.JOINT_REVOLUTE]
        assert [infos[i][1].decode() for i in revolute] == list(HAND_JOINT_NAMES)
        rig = load_default_rig()
        target = 0.3 * rig.joint_lower[7:] + 0.7 * rig.joint_upper[7:]  # a closed-ish, asymmetric pose
        for index, angle in zip(revolute, target):
            pybullet.resetJointState(body, index, angle, physicsClientId=client)
        pybullet.setJointMotorControlArray(
            body,
            revolute,
            pybullet.POSITION_CONTROL,
            targetPositions=target.tolist(),
            forces=[2.0] * len(revolute),
            physicsClientId=client,
        )
        for _ in range(200):
            pybullet.stepSimulation(physicsClientId=client)
        states = pybullet.getJointStates(body, revolute, physicsClientId=client)
    finally:
        pybullet.disconnect(client)
    angles = np.array([s[0] for s in states])
    velocities = np.array([s[1] for s in states])
    assert np.all(np.isfinite(angles))
    assert np.abs(angles - target).max() < 0.02
    assert np.abs(velocities).max() < 0.1
