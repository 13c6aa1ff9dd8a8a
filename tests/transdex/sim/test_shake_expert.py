"""transdex/sim/experts/shake.py: the pinch fits the neck, a scripted episode shakes its flask, the
same episode with the shaking fingers pressed still is judged not shaken, and one whose pinch opens
after the lift is dropped, timed; a pinch low on the neck survives a grasp a little too high."""

from __future__ import annotations

import numpy as np
import pytest

from formats.rig import load_default_rig
from transdex.geometry.transforms import invert_pose, transform_points
from transdex.robot import RobotModel
from transdex.sim.experts.base import Command
from transdex.sim.experts.shake import THUMB_INDEX_JOINT_NAMES, ShakeConfig, ShakeExpert, pinch_configuration
from transdex.sim.recorder import evaluate_expert, expert_rng
from transdex.sim.rollout import run
from transdex.sim.scene import RigScene

SEED = 0  # a wide-neck flask: window RMS 0.87 rad/s shaking, 0.04 pressed still (threshold 0.3)


def pad_centre_and_normal(model: RobotModel, q: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean taxel position (palm frame, m) and the normal of one pad."""
    start = 0
    for pad in model.rig.tactile.pads:
        if pad.name == name:
            break
        start += pad.taxel_count
    positions, normals = model.taxels(q[None])
    palm_from_base = invert_pose(model.link_pose(q[None], model.rig.ee_link)[0])
    taxels = slice(start, start + pad.taxel_count)
    return transform_points(palm_from_base, positions[0, taxels]).mean(0), palm_from_base[:3, :3] @ normals[
        0, start
    ]


@pytest.mark.parametrize("radius_m", [0.011, 0.025])  # the narrowest and widest necks
def test_pinch_touches_both_sides_of_the_neck(radius_m: float) -> None:
    model = RobotModel.from_rig(load_default_rig())
    pinch = pinch_configuration(model, radius_m)
    q = np.zeros(len(model.rig.joint_names))
    q[[model.rig.joint_names.index(n) for n in THUMB_INDEX_JOINT_NAMES]] = pinch.joints
    assert np.all(q >= model.rig.joint_lower) and np.all(q <= model.rig.joint_upper)
    thumb, thumb_normal = pad_centre_and_normal(model, q, "thumb_tip")
    index, index_normal = pad_centre_and_normal(model, q, "index_tip")
    assert np.linalg.norm(thumb - index) == pytest.approx(2 * radius_m, abs=1e-3)
    assert thumb_normal @ index_normal < -0.99
    np.testing.assert_allclose(0.5 * (thumb + index), pinch.centre_palm_m, atol=1e-3)


def test_expert_shakes_the_flask() -> None:
    outcome = evaluate_expert("shake", SEED)
    assert outcome.success, outcome
    assert outcome.score == 1.0
    assert outcome.metrics["swinging_s"] >= ShakeConfig().min_shake_s
    assert outcome.metrics["grasp_s"] > 0 and "dropped_s" not in outcome.metrics


def test_fingers_pressed_still_is_not_shaken() -> None:
    # The paper's failure mode: middle, ring and pinky held against the flask instead of striking it.
    expert = ShakeExpert(ShakeConfig(push_rad=0.0, retract_rad=0.0))
    with RigScene(load_default_rig()) as scene:
        expert.setup(scene, expert_rng(SEED))
        run(scene, expert, expert.duration_s)
        outcome = expert.outcome(scene)
    assert (outcome.success, outcome.reason, outcome.score) == (False, "not_shaken", 0.0), outcome
    assert outcome.metrics["swinging_s"] == 0.0 and outcome.metrics["held_s"] > ShakeConfig().min_shake_s


class OpensAfterTheLift(ShakeExpert):
    """The expert, but thumb and index open (the approach's jaw) from ``open_s`` on."""

    def __init__(self, open_s: float):
        super().__init__()
        self.open_s = open_s

    def command(self, t_s: float, scene: RigScene) -> Command:
        command = super().command(t_s, scene)
        if t_s >= self.open_s:
            command.hand_q[:7] = self._open_hand[:7]
        return command


def test_a_drop_is_timed_after_the_grasp() -> None:
    probe = ShakeExpert()
    with RigScene(load_default_rig()) as scene:
        probe.setup(scene, expert_rng(SEED))
    open_s = float(probe._ends[2]) + 0.2  # just after the lift: lifted, not yet shaken
    expert = OpensAfterTheLift(open_s)
    with RigScene(load_default_rig()) as scene:
        expert.setup(scene, expert_rng(SEED))
        run(scene, expert, expert.duration_s)
        outcome = expert.outcome(scene)
    assert outcome.reason == "dropped", outcome
    metrics = outcome.metrics
    assert metrics["grasp_s"] < open_s < metrics["dropped_s"] < open_s + 1.0
    assert metrics["swinging_before_drop_s"] < ShakeConfig().min_shake_s


@pytest.mark.parametrize("seed", [2, 4])  # seeds whose old 10-round teleport stopped 29-33 mm short
def test_the_palm_follows_the_approach_from_its_first_frame(seed: int) -> None:
    expert = ShakeExpert()
    errors: list[float] = []
    with RigScene(load_default_rig(), expert.scene_config) as scene:
        expert.setup(scene, expert_rng(seed))
        first = expert.command(0.0, scene).base_from_ee
        np.testing.assert_allclose(first[:3, 3], scene.ee_pose()[:3, 3], atol=1e-4)

        def track(t_s: float, scene: RigScene, command: Command) -> None:
            errors.append(float(np.linalg.norm(scene.ee_pose()[:3, 3] - command.base_from_ee[:3, 3])))

        run(scene, expert, 0.6, [track])
    # Planned from the start it had not reached, the palm trailed its commands by 23-28 mm at 0.4 s.
    assert max(errors) < 2e-3


class PinchesHigher(ShakeExpert):
    """The expert with every arm command moved up by ``offset_m``: a policy whose grasp lands a little high."""

    def __init__(self, offset_m: float, config: ShakeConfig):
        super().__init__(config)
        self.offset_m = offset_m

    def command(self, t_s: float, scene: RigScene) -> Command:
        command = super().command(t_s, scene)
        pose = command.base_from_ee.copy()
        pose[2, 3] += self.offset_m
        return Command(pose, command.hand_q)


@pytest.mark.parametrize(
    "pinch_above_shoulder_m, shaken",
    [(0.004, True), (1.0, False)],  # 1.0: capped at 6 mm under the rim
)
def test_a_pinch_low_on_the_neck_survives_a_grasp_8_mm_high(
    pinch_above_shoulder_m: float, shaken: bool
) -> None:
    config = ShakeConfig(pinch_above_shoulder_m=pinch_above_shoulder_m)
    expert = PinchesHigher(0.008, config)
    with RigScene(load_default_rig(), expert.scene_config) as scene:
        expert.setup(scene, expert_rng(1000))
        run(scene, expert, expert.duration_s)
        outcome = expert.outcome(scene)
    assert outcome.success == shaken, outcome
    if not shaken:
        assert outcome.reason == "dropped"
