"""The rotate expert: turn a standing glass cup about its vertical axis in repeated thumb-finger strokes.

The hand holds the reference side pose (fingers along +x, palm facing +y, thumb up), so the cup's
axis is parallel to the palm's y. It descends over the cup with the thumb opened out in front of the
palm and the index and middle fingers nearly straight, so the cup stands between the thumb tip (on
the cup's outer side) and the index / middle tips (on its distal side). Each stroke then:

1. contact: close along a synergy until ``object_contacts`` shows the thumb and the index or middle
   finger, then squeeze a little past that point;
2. sweep: thumb and fingers move in opposite tangential directions, a couple about the cup's axis,
   made by turning the whole hand counter-clockwise (seen from above) about that axis (the mirror of
   the paper's thumb-out, fingers-in sense; see ``RotateConfig.sweep_deg``);
3. release: open back to the pre-shape;
4. return: turn the hand back about the cup's current axis, ready for the next contact.

The cup stays on the table throughout. The expert reads privileged state (cup pose, contacts) to plan,
as a teleoperator looks at the scene; its commands are EE targets and hand joint targets only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet

from formats.errors import ConfigError
from transdex.geometry.transforms import matrix_from_axis_angle, tilt_from_vertical
from transdex.sim.experts.base import Command, Outcome, SceneObject
from transdex.sim.glass_body import base_from_glass, create_glass_body
from transdex.sim.glassware import GlassSpec, max_radius, rim_height, sample_glass
from transdex.sim.scene import RigScene, SceneConfig

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RotateConfig:
    """Randomisation ranges, the grasp, the strokes and the success thresholds of the rotate task."""

    category: str = "water_cup"
    shape_candidates: int = 200  # shape_index drawn among the fitting ones of [0, shape_candidates)
    glass_seed: int = 0  # sample_glass's corpus seed: the shapes of corpus 0
    # The open thumb-index pinch spans about 100 mm: wider cups cannot pass between thumb and fingers.
    max_cup_radius_m: float = 0.039
    # The highest contact (thumb tip) sits about 80 mm above the table: lower cups would slip under it.
    min_cup_height_m: float = 0.09
    # Nominal cup position: 5 cm further out than docs/rig.md's (0.6, 0), where the iiwa's elbow
    # (joint 4) runs into its limit with the palm this low and this close to the base.
    cup_xy_m: tuple[float, float] = (0.65, 0.0)
    position_jitter_m: float = 0.02
    # Hand pre-shape (synergy 0) and a closure past any cup (synergy 1), in hand-action order;
    # found by forward kinematics: the open thumb and index tip pads are ~100 mm apart.
    hand_open: tuple[float, ...] = (
        (1.3, -0.35, -0.2, -0.2) + (-0.25, 0.2, 0.0) * 2 + (0.0, 0.0, 0.0) + (0.3, 0.0, 0.0)
    )
    hand_close: tuple[float, ...] = (
        (1.3, 0.5, 0.4, 0.4) + (-0.25, 1.4, 0.8) * 2 + (0.0, 0.0, 0.0) + (0.3, 0.0, 0.0)
    )
    # Palm-frame z of the cup's axis: the middle of the open thumb and index tip pads (FK); its palm x
    # is the cup radius plus this gap, so the nearly straight fingers clear the cup.
    grasp_centre_z_m: float = 0.142
    palm_to_cup_m: float = 0.027
    # Fingers pitched down about the palm normal, so the iiwa's wrist (link 7, ~70 mm in radius
    # around the flange axis) stays above the table while the contacts stay low on the cup. At 0.2
    # the grip held the cup tilted 12-16 deg (of the 20 allowed) through every sweep; at 0.1 it holds
    # it at 5-10 deg and no robot link touches the table (seeds 0-19 and 1000-1019).
    finger_pitch_rad: float = 0.1
    grasp_height_m: float = 0.05  # the grasp centre above the table
    # Released, the hand backs off this far along -palm z (towards the wrist), so the thumb tip, on
    # the cup's outer proximal side, does not drag the cup back while the hand turns back.
    retract_m: float = 0.02
    # The cup's own friction coefficient (pybullet multiplies the two bodies'): 0.4 x the table's 0.6
    # lets a pushed cup slide before it tips (tipping takes ~0.8 N at the contacts' height), and
    # 0.4 x the fingers' 1.2 still grips it.
    cup_friction: float = 0.4
    approach_lift_m: float = 0.07  # the hand starts this far above the grasp height
    approach_s: tuple[float, float] = (0.9, 1.2)
    start_blend: float = 1.0 / 3.0  # of the approach: where the palm started blends into the plan by then
    contact_s: float = 0.6  # closing at most this long, then the sweep starts regardless
    closing_rate_per_s: float = 2.0  # synergy units per second
    squeeze: float = 0.03  # synergy units past first contact: the grip force
    # Hand turn per stroke, counter-clockwise seen from above: the index / middle tips (distal side)
    # move out and the thumb (outer side) in. The paper's sense (thumb out, fingers in) reached 90
    # degrees in only 6 of the first 10 seeds with this grasp, this one in 20 of 20. The cup follows ~80 %.
    sweep_deg: tuple[float, float] = (38.0, 46.0)
    sweep_s: tuple[float, float] = (0.9, 1.2)
    release_s: tuple[float, float] = (0.3, 0.4)
    return_s: tuple[float, float] = (0.6, 0.8)
    strokes: int = 3  # ~40 degrees each: ~120 degrees in all, a margin over the 90 needed
    end_margin_s: float = 0.3  # after the last stroke: the outcome is judged at rest
    # Success (paper): the cup remains standing and turns more than 90 degrees in total.
    min_rotation_deg: float = 90.0
    max_tilt_deg: float = 20.0  # "remains standing": its axis never further than this from vertical
    max_base_rise_m: float = 0.03  # the bottom centre this far up (lifted, or tipped on its rim)
    table_half_extents_m: tuple[float, float] = (0.45, 0.6)  # of SceneConfig's table, around it
    table_centre_xy_m: tuple[float, float] = (0.65, 0.0)


@dataclass(frozen=True)
class _Stroke:
    start_s: float
    phase_end_s: tuple[float, float, float, float]  # end of contact, sweep, release, return
    sweep_rad: float


class RotateExpert:
    """Scripted expert for the paper's "Rotating Glass Cup" task."""

    task = "rotate"

    def __init__(self, config: RotateConfig = RotateConfig()):
        self.config = config
        self.duration_s = 0.0
        self.objects: list[SceneObject] = []
        self.scene_config = SceneConfig()

    # -- set-up --------------------------------------------------------------------------------

    def setup(self, scene: RigScene, rng: np.random.Generator) -> None:
        """Place a random fitting cup at a random pose and plan the strokes' timing."""
        c = self.config
        fitting = [
            i for i in range(c.shape_candidates) if self._fits(sample_glass(c.category, i, c.glass_seed))
        ]
        if not fitting:
            raise ConfigError(
                "max_cup_radius_m", f"no {c.category} among {c.shape_candidates} shapes fits the hand"
            )
        self.spec = sample_glass(c.category, int(rng.choice(fitting)), c.glass_seed)
        self.cup_radius_m = max_radius(self.spec)
        xy = np.asarray(c.cup_xy_m) + rng.uniform(-c.position_jitter_m, c.position_jitter_m, 2)
        yaw = float(rng.uniform(-np.pi, np.pi))
        self.body = create_glass_body(
            scene.client,
            self.spec,
            [xy[0], xy[1], scene.rig.table_top_z_m],
            [0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)],
        )
        self.objects = [
            SceneObject(
                self.body,
                "glass",
                True,
                {
                    "object_id": self.spec.object_id,
                    "category": self.spec.category,
                    "shape_index": self.spec.shape_index,
                    "x_m": float(xy[0]),
                    "y_m": float(xy[1]),
                    "yaw_rad": yaw,
                },
            )
        ]
        pybullet.changeDynamics(self.body, -1, lateralFriction=c.cup_friction, physicsClientId=scene.client)
        self.table_z = scene.rig.table_top_z_m
        self.reference = scene.rig.ee_reference
        self.hand_open = np.array(c.hand_open)
        self.hand_close = np.array(c.hand_close)

        self.approach_end_s = float(rng.uniform(*c.approach_s))
        t = self.approach_end_s
        self.strokes: list[_Stroke] = []
        for _ in range(c.strokes):
            ends = [t + c.contact_s]
            for low_high in (c.sweep_s, c.release_s, c.return_s):
                ends.append(ends[-1] + float(rng.uniform(*low_high)))
            self.strokes.append(_Stroke(t, tuple(ends), float(np.radians(rng.uniform(*c.sweep_deg)))))
            t = ends[-1]
        self.duration_s = t + c.end_margin_s

        # The start pose: the approach's first target (the grasp pose, lifted, backed off, turned to the
        # first stroke's start).
        self.axis_xy = xy.copy()
        self.yaw_rad = -0.5 * self.strokes[0].sweep_rad
        start = self._ee_target(self.yaw_rad, c.approach_lift_m, c.retract_m)
        q = scene.joint_positions()
        q[scene.rig.hand_action_indices] = self.hand_open
        # With the elbow at its limit the teleport can settle short of ``start`` (3-6 mm on 4 of seeds 0-19
        # and 1000-1019). The approach starts where the palm is and blends into the planned one, so a
        # recording's first action is its state (a jump there is what a policy copying its state would
        # never make).
        self.start_offset_m = scene.teleport(start, q)[:3, 3] - start[:3, 3]

        self.closure = 0.0
        self.grip: float | None = None  # synergy value at which the current stroke made contact
        self.stroke_index = -1
        self.grasped_strokes = 0  # the expert's own count, for its strokes' grip
        self.grasped = False  # the judge's: thumb and index or middle touched the cup at some tick
        self.observed_t_s = 0.0
        self.previous_pose = base_from_glass(scene.client, self.body)
        self.rotation_rad = 0.0
        self.max_tilt_deg = 0.0
        self.left_table = False
        self.knocked: tuple[float, float] | None = None  # (t_s, turn in rad) at the first knocked-over tick
        self.last_t_s = 0.0
        logger.debug(
            "rotate: %s at (%.3f, %.3f), %d strokes, %.1f s",
            self.spec.object_id,
            xy[0],
            xy[1],
            c.strokes,
            self.duration_s,
        )

    def _fits(self, spec: GlassSpec) -> bool:
        return (
            max_radius(spec) <= self.config.max_cup_radius_m
            and rim_height(spec) >= self.config.min_cup_height_m
        )

    def _ee_target(self, yaw_rad: float, lift_m: float, retract_m: float = 0.0) -> FloatArray:
        """(4, 4) EE pose: the reference side pose with the grasp centre on the cup axis, turned by
        ``yaw_rad`` about that (vertical) axis, raised by ``lift_m`` and backed off by ``retract_m``
        along -palm z."""
        c = self.config
        rotation = (
            matrix_from_axis_angle([0.0, 0.0, 1.0], yaw_rad)
            @ self.reference
            @ matrix_from_axis_angle([1.0, 0.0, 0.0], c.finger_pitch_rad)
        )
        pose = np.eye(4)
        pose[:3, :3] = rotation
        axis = np.array([self.axis_xy[0], self.axis_xy[1], self.table_z + c.grasp_height_m + lift_m])
        centre = np.array([self.cup_radius_m + c.palm_to_cup_m, 0.0, c.grasp_centre_z_m + retract_m])
        pose[:3, 3] = axis - rotation @ centre
        return pose

    # -- control -------------------------------------------------------------------------------

    def command(self, t_s: float, scene: RigScene) -> Command:
        c = self.config
        dt = max(t_s - self.last_t_s, 0.0)
        self.last_t_s = t_s
        if t_s < self.approach_end_s:
            lift = c.approach_lift_m * (1.0 - _smooth(t_s / self.approach_end_s))
            pose = self._ee_target(self.yaw_rad, lift, c.retract_m)
            pose[:3, 3] += self.start_offset_m * (1.0 - _smooth(t_s / (c.start_blend * self.approach_end_s)))
            return Command(pose, self.hand_open.copy())
        index = next((i for i, s in enumerate(self.strokes) if t_s < s.phase_end_s[-1]), None)
        if index is None:  # after the last stroke: hold open, where the last return left the hand
            return Command(self._ee_target(self.yaw_rad, 0.0, c.retract_m), self.hand_open.copy())
        stroke = self.strokes[index]
        if index != self.stroke_index:
            self._start_stroke(index, scene)
        contact_end, sweep_end, release_end, return_end = stroke.phase_end_s
        retract = 0.0
        if t_s < contact_end:
            retract = c.retract_m * (1.0 - _smooth((t_s - stroke.start_s) / (0.5 * c.contact_s)))
            if self.grip is None:
                if self._touching(scene):
                    self.grip = self.closure
                    self.grasped_strokes += 1
                else:
                    self.closure = min(1.0, self.closure + c.closing_rate_per_s * dt)
            if self.grip is not None:
                self.closure = min(1.0, self.closure + c.closing_rate_per_s * dt, self.grip + c.squeeze)
            self.yaw_rad = self.stroke_yaw0
        elif t_s < sweep_end:
            a = _smooth((t_s - contact_end) / (sweep_end - contact_end))
            self.yaw_rad = self.stroke_yaw0 + a * stroke.sweep_rad
        elif t_s < release_end:
            if self._release_from is None:
                self._release_from = self.closure
            a = (t_s - sweep_end) / (release_end - sweep_end)
            self.closure = (1.0 - a) * self._release_from
            retract = c.retract_m * _smooth(a)
            self.yaw_rad = self.stroke_yaw0 + stroke.sweep_rad
        else:
            self.closure = 0.0
            retract = c.retract_m
            a = _smooth((t_s - release_end) / (return_end - release_end))
            next_yaw = -0.5 * self.strokes[min(index + 1, len(self.strokes) - 1)].sweep_rad
            self.yaw_rad = (1 - a) * (self.stroke_yaw0 + stroke.sweep_rad) + a * next_yaw
        hand = self.hand_open + self.closure * (self.hand_close - self.hand_open)
        return Command(self._ee_target(self.yaw_rad, 0.0, retract), hand)

    def _start_stroke(self, index: int, scene: RigScene) -> None:
        """Begin stroke ``index``: aim at the cup's current axis, open, and forget the last contact."""
        self.stroke_index = index
        self.axis_xy = base_from_glass(scene.client, self.body)[:2, 3].copy()
        self.stroke_yaw0 = -0.5 * self.strokes[index].sweep_rad
        self.yaw_rad = self.stroke_yaw0
        self.closure = 0.0
        self.grip = None
        self._release_from: float | None = None  # closure when the release began

    def _touching(self, scene: RigScene) -> bool:
        """Whether the thumb and the index or middle finger both touch the cup."""
        links = scene.object_contacts(self.body)
        names = {name for name, index in scene.link_indices.items() if index in links}
        thumb = any(n.startswith("thumb") for n in names)
        return thumb and any(n.startswith(("index", "middle")) for n in names)

    # -- judging -------------------------------------------------------------------------------

    def observe(self, t_s: float, scene: RigScene) -> None:
        """Accumulate the cup's turn about its own axis (unwrapped tick by tick), its tilt, and whether
        it left the table."""
        c = self.config
        self.observed_t_s = t_s
        self.grasped = self.grasped or self._touching(scene)
        pose = base_from_glass(scene.client, self.body)
        relative = self.previous_pose[:3, :3].T @ pose[:3, :3]
        self.rotation_rad += float(
            np.arctan2(relative[1, 0] - relative[0, 1], relative[0, 0] + relative[1, 1])
        )
        self.previous_pose = pose
        tilt = float(np.degrees(tilt_from_vertical(pose)))
        self.max_tilt_deg = max(self.max_tilt_deg, tilt)
        offset = np.abs(pose[:2, 3] - np.asarray(c.table_centre_xy_m))
        if pose[2, 3] - self.table_z > c.max_base_rise_m or np.any(
            offset > np.asarray(c.table_half_extents_m)
        ):
            self.left_table = True
        if self.knocked is None and (self.max_tilt_deg > c.max_tilt_deg or self.left_table):
            self.knocked = (t_s, self.rotation_rad)

    def outcome(self, scene: RigScene) -> Outcome:
        c = self.config
        rotation_deg = float(np.degrees(abs(self.rotation_rad)))
        finished = self.observed_t_s >= self.strokes[-1].phase_end_s[-1]
        metrics = {
            "rotation_deg": rotation_deg,
            "max_tilt_deg": self.max_tilt_deg,
            "left_table": float(self.left_table),
            "grasped": float(self.grasped),
            "cup_radius_m": float(self.cup_radius_m),
            "cup_height_m": float(rim_height(self.spec)),
        }
        if self.knocked is not None:
            # When it tipped, and how far it had turned by then: a cup knocked over after the task's
            # turn is a different failure from one knocked over on the first stroke.
            metrics["knocked_s"] = self.knocked[0]
            metrics["rotation_before_knock_deg"] = float(np.degrees(abs(self.knocked[1])))
            reason = "knocked_over"
        elif rotation_deg > c.min_rotation_deg:
            reason = "rotated"
        elif not self.grasped:
            reason = "never_grasped"
        elif finished:
            reason = "too_little_rotation"
        else:
            reason = "timeout"
        success = reason == "rotated"
        return Outcome(success, reason, 1.0 if success else 0.0, metrics)


def _smooth(a: float) -> float:
    """Smoothstep of ``a`` clipped to [0, 1]: zero velocity at both ends."""
    a = min(max(a, 0.0), 1.0)
    return a * a * (3.0 - 2.0 * a)
