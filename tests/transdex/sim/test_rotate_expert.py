"""The rotate expert: one seeded episode succeeds, and its criterion rejects tipped, truncated runs."""

import numpy as np
import pybullet
import pytest

from formats.rig import load_default_rig
from transdex.sim.experts.rotate import RotateExpert
from transdex.sim.glass_body import base_from_glass
from transdex.sim.recorder import evaluate_expert, expert_rng
from transdex.sim.scene import RigScene

SUCCEEDING_SEED = 0  # one of the seeds docs/sim/experts.md reports as a success


@pytest.fixture
def scene():
    with RigScene(load_default_rig()) as scene:
        yield scene


def _turn_cup(scene: RigScene, expert: RotateExpert, yaw_rad: float, tilt_rad: float = 0.0) -> None:
    """Teleport the cup, keeping its bottom centre, to ``yaw_rad`` about z then ``tilt_rad`` about x."""
    position = base_from_glass(scene.client, expert.body)[:3, 3]
    yaw = np.array([0.0, 0.0, np.sin(yaw_rad / 2), np.cos(yaw_rad / 2)])
    tilt = np.array([np.sin(tilt_rad / 2), 0.0, 0.0, np.cos(tilt_rad / 2)])
    orientation = pybullet.multiplyTransforms([0, 0, 0], tilt, [0, 0, 0], yaw)[1]
    com = pybullet.getDynamicsInfo(expert.body, -1, physicsClientId=scene.client)[3]
    centre = (
        np.asarray(position) + np.asarray(pybullet.getMatrixFromQuaternion(orientation)).reshape(3, 3) @ com
    )
    pybullet.resetBasePositionAndOrientation(
        expert.body, centre.tolist(), orientation, physicsClientId=scene.client
    )


def test_seeded_episode_turns_the_cup_past_90_degrees():
    outcome = evaluate_expert("rotate", SUCCEEDING_SEED)
    assert outcome.success, outcome
    assert outcome.metrics["rotation_deg"] > 90.0
    assert outcome.metrics["max_tilt_deg"] <= 20.0
    assert "knocked_s" not in outcome.metrics


@pytest.mark.parametrize("seed", [2, 7, 1017])  # seeds whose teleport stops 3-6 mm short
def test_the_approach_starts_where_the_palm_is_and_joins_the_plan(scene, seed):
    expert = RotateExpert()
    expert.setup(scene, expert_rng(seed))
    first = expert.command(0.0, scene).base_from_ee
    np.testing.assert_allclose(first[:3, 3], scene.ee_pose()[:3, 3], atol=1e-4)
    assert np.linalg.norm(expert.start_offset_m) > 1e-3  # there was something to blend
    joined = expert.config.start_blend * expert.approach_end_s
    blended = expert.command(joined, scene).base_from_ee
    expert.start_offset_m = np.zeros(3)  # the planned approach, as if the teleport had reached it
    np.testing.assert_allclose(blended, expert.command(joined, scene).base_from_ee, atol=1e-9)


def test_truncated_episode_fails_with_timeout():
    outcome = evaluate_expert("rotate", SUCCEEDING_SEED, seconds=3.0)
    assert not outcome.success
    assert outcome.reason == "timeout"
    assert outcome.metrics["rotation_deg"] < 90.0


def test_rotation_is_unwrapped_past_half_a_turn(scene):
    expert = RotateExpert()
    expert.setup(scene, expert_rng(1))
    start = float(np.arctan2(expert.previous_pose[1, 0], expert.previous_pose[0, 0]))
    for step in range(1, 11):  # ten 30-degree steps: 300 degrees, across the +-180 wrap
        _turn_cup(scene, expert, start + np.radians(30.0 * step))
        expert.observe(0.01 * step, scene)
    assert expert.outcome(scene).metrics["rotation_deg"] == pytest.approx(300.0, abs=0.5)


def test_tipped_cup_is_knocked_over_even_after_enough_rotation(scene):
    expert = RotateExpert()
    expert.setup(scene, expert_rng(1))
    start = float(np.arctan2(expert.previous_pose[1, 0], expert.previous_pose[0, 0]))
    for step in range(1, 5):
        _turn_cup(scene, expert, start + np.radians(30.0 * step))
        expert.observe(0.01 * step, scene)
    _turn_cup(scene, expert, start + np.radians(120.0), tilt_rad=np.radians(35.0))
    expert.observe(0.05, scene)
    outcome = expert.outcome(scene)
    assert not outcome.success
    assert outcome.reason == "knocked_over"
    assert outcome.metrics["max_tilt_deg"] == pytest.approx(35.0, abs=0.5)
    assert outcome.metrics["knocked_s"] == pytest.approx(0.05)
    assert outcome.metrics["rotation_before_knock_deg"] == pytest.approx(120.0, abs=0.5)
