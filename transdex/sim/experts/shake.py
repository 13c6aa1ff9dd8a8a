"""The shaking-flask expert: pinch a conical flask's neck with thumb and index, lift it, and swing it
back and forth by striking its body with the middle, ring and pinky fingers (paper, Sec. IV-B).

The paper shakes for over half a minute, until the solution changes colour; the simulation has no
chemistry, so the shaking phase is scaled to 4-6 s (10-18 strokes at 2-3 Hz) and success is judged on
what the colour change stands for: the flask kept swinging the whole phase, and was never dropped.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from formats.rig import Rig
from transdex.geometry.transforms import invert_pose, matrix_from_axis_angle, rotation_angle_between
from transdex.robot import RobotModel
from transdex.robot.hand import segment_links
from transdex.sim.experts.base import Command, Outcome, SceneObject
from transdex.sim.glass_body import base_from_glass, create_glass_body
from transdex.sim.glassware import GlassCategory, mouth_radius, rim_height, sample_glass
from transdex.sim.scene import RigScene, SceneConfig, home_configuration

logger = logging.getLogger(__name__)

# The thumb-index tip pinch of the generated hand (tests/transdex/geometry/test_tactile_layout.py): thumb
# spread, cmc, mcp, ip flexion, then index spread, mcp, pip flexion (rad). The pinch of a neck is
# solved from it (``pinch_configuration``).
TIP_PINCH = (1.15, -0.108, -0.126, -0.161, -0.3, 1.128, -0.049)
THUMB_INDEX_JOINT_NAMES = (
    "thumb_cmc_spread",
    "thumb_cmc_flex",
    "thumb_mcp_flex",
    "thumb_ip_flex",
    "index_mcp_spread",
    "index_mcp_flex",
    "index_pip_flex",
)
# Backed off from the pinch for the approach (rad, added to thumb cmc, mcp, ip, index mcp and pip,
# then clipped to the joint limits): the thumb opens as far as its flexion goes, since on narrow
# necks a thumb opened by its ip joint alone still catches the neck as it slides in.
JAW_OPENING_RAD = (-1.0, -1.0, -0.35, -0.45, -0.1)
JAW_OPENING_SLOTS = (1, 2, 3, 5, 6)
THUMB_INDEX_JOINTS = slice(0, 7)  # their slots in the 16-joint hand action
SHAKING_FINGERS = ("middle", "ring", "pinky")
SHAKING_FLEX_SLOTS = (8, 9, 11, 12, 14, 15)  # their mcp and pip flexion, in the hand action


@dataclass(frozen=True)
class ShakeConfig:
    """Randomisation, motion and success thresholds of the shaking expert."""

    categories: tuple[GlassCategory, ...] = ("conical_flask_narrow", "conical_flask_wide")
    shape_count: int = 1000  # shape indices drawn from [0, shape_count)
    glass_seed: int = 0  # corpus seed of sample_glass; the shape index carries the variety
    centre_xy_m: tuple[float, float] = (0.6, 0.0)  # docs/rig.md: objects around (0.6, 0) on the table
    position_jitter_m: float = 0.02  # uniform in each of x and y
    approach_m: float = 0.07  # the neck starts this far out of the jaw and slides in along it
    approach_s: tuple[float, float] = (1.0, 1.4)
    # The pinch's height above the neck's shoulder; None: halfway up the neck, at least 12 mm above the
    # shoulder. 0.004 tolerates a grasp pose 8 mm too high (20 of 20 against 12 of 20) but gave TransDex no
    # gain (stop 37, docs/sim/experts.md), so the default stays.
    pinch_above_shoulder_m: float | None = None
    close_s: tuple[float, float] = (0.6, 0.8)  # thumb and index from open to the pinch
    squeeze: float = 0.1  # fraction of the open-to-pinch path driven past the touching pinch
    lift_m: float = 0.04  # high enough that a dropped flask is unambiguous
    lift_s: tuple[float, float] = (0.8, 1.1)
    feel_s: tuple[float, float] = (0.6, 0.8)  # the shaking fingers curl onto the flask
    frequency_hz: tuple[float, float] = (2.0, 3.0)  # a human's wrist-free finger flick
    shake_s: tuple[float, float] = (4.0, 6.0)  # the paper's >30 s, scaled (module docstring)
    hold_s: float = 0.6
    rest_flex_rad: float = 0.1  # middle, ring, pinky flexion (mcp and pip alike) until they feel
    max_flex_rad: float = 1.2  # the feel stops here if the flask is out of reach
    # Strokes of 0.38 rad: harder ones (0.65) swing the flask further but slide it ~1 mm down the
    # pinch per stroke, and drop a third of the flasks within 5 s (measured on seeds 0-3).
    push_rad: float = 0.08  # a stroke's flexion past the touch: how far it pushes the body
    retract_rad: float = 0.3  # a stroke's flexion back from the touch; push = retract = 0: pressed still
    # Success thresholds (measured, docs/sim/experts.md): the flask's angular speed relative to the
    # palm, RMS over every 1 s window of a stretch of min_shake_s after the grasp, must stay above this.
    # Seeds 0-19 shake at 0.58-3.0 rad/s (wide necks 0.58-0.9, narrow 1.9-3.0); fingers pressed
    # still give 0.04-0.05: 0.3 leaves a factor of about 2 below the weakest shake, 6 above pressed.
    min_swing_rms_rad_s: float = 0.3
    window_s: float = 1.0
    min_shake_s: float = 4.0  # seconds of swinging the task asks for: the expert's shortest shaking phase
    # Flask bottom this close to the table: resting on it, dropped. Not higher: a held flask slides
    # down the pinch by up to 25 mm over the shaking (measured), which is slipping, not dropping.
    drop_height_m: float = 0.005
    max_release_s: float = 0.25  # neither thumb nor index on the flask longer than this: dropped


@dataclass(frozen=True)
class Pinch:
    """A thumb-index pinch of a cylinder: the seven joints (rad, ``THUMB_INDEX_JOINT_NAMES``) and,
    in the palm frame, the cylinder's centre between the tip pads (m), the jaw's open direction
    (unit: the common direction of the two distal segments, along which the neck slides in) and the
    pinch axis."""

    joints: npt.NDArray[np.float64]
    centre_palm_m: npt.NDArray[np.float64]
    jaw_palm: npt.NDArray[np.float64]
    axis_palm: npt.NDArray[np.float64]  # unit, from the index pad towards the thumb pad


def pinch_configuration(model: RobotModel, radius_m: float) -> Pinch:
    """Thumb and index joints whose tip pads touch a cylinder of ``radius_m`` from opposite sides.

    Least squares from the tip pinch: the thumb pad centre on the index pad's normal at 2 r, the pad
    normals opposed, and a small pull towards ``TIP_PINCH`` that picks one of the many solutions.
    """
    rig = model.rig
    slots = [rig.joint_names.index(name) for name in THUMB_INDEX_JOINT_NAMES]
    pads = {pad.name: pad for pad in rig.tactile.pads}
    palm_index = model.tree.link_index(rig.ee_link)

    def palm_from(x: npt.NDArray[np.float64], link: str) -> npt.NDArray[np.float64]:
        q = np.zeros((1, len(rig.joint_names)))
        q[0, slots] = x
        poses = model.link_poses(q)[0]
        return invert_pose(poses[palm_index]) @ poses[model.tree.link_index(link)]

    def tip(x: npt.NDArray[np.float64], name: str) -> npt.NDArray[np.float64]:
        return palm_from(x, pads[name].link) @ pads[name].link_from_pad.matrix()

    def residuals(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        thumb, index = tip(x, "thumb_tip"), tip(x, "index_tip")
        gap = thumb[:3, 3] - index[:3, 3] - 2 * radius_m * index[:3, 2]
        # 1 cm of gap weighs as 1 rad of normal misalignment; the pull is 20x weaker.
        return np.concatenate([100 * gap, thumb[:3, 2] + index[:3, 2], 0.05 * (x - np.asarray(TIP_PINCH))])

    solution = least_squares(
        residuals, np.asarray(TIP_PINCH), bounds=(rig.joint_lower[slots], rig.joint_upper[slots])
    )
    thumb, index = tip(solution.x, "thumb_tip"), tip(solution.x, "index_tip")
    jaw = palm_from(solution.x, "thumb_distal")[:3, 2] + palm_from(solution.x, "index_distal")[:3, 2]
    return Pinch(
        solution.x, 0.5 * (thumb[:3, 3] + index[:3, 3]), jaw / np.linalg.norm(jaw), index[:3, 2].copy()
    )


@dataclass
class _Track:
    """What observe() records at every control tick from the grasp on (time s, flags, poses)."""

    t_s: list[float] = field(default_factory=list)
    pinched: list[bool] = field(default_factory=list)  # thumb and index both on the flask
    held: list[bool] = field(default_factory=list)  # thumb or index on the flask
    bottom_z_m: list[float] = field(default_factory=list)
    palm_from_flask: list[npt.NDArray[np.float64]] = field(default_factory=list)


class ShakeExpert:
    """Scripted teleoperator of the shaking task: approach, pinch, lift, shake, hold."""

    task = "shake"

    def __init__(self, config: ShakeConfig = ShakeConfig()):
        self.config = config
        self.objects: list[SceneObject] = []
        self.duration_s = 0.0
        self._track = _Track()
        self.scene_config = SceneConfig()
        self._grasped = False

    # -- set-up ------------------------------------------------------------------------------

    def setup(self, scene: RigScene, rng: np.random.Generator) -> None:
        c = self.config
        category = c.categories[int(rng.integers(len(c.categories)))]
        shape_index = int(rng.integers(c.shape_count))
        spec = sample_glass(category, shape_index, c.glass_seed)
        xy = np.asarray(c.centre_xy_m) + rng.uniform(-c.position_jitter_m, c.position_jitter_m, 2)
        yaw = float(rng.uniform(-np.pi, np.pi))
        body = create_glass_body(
            scene.client,
            spec,
            [xy[0], xy[1], scene.rig.table_top_z_m],
            [0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)],
        )
        self.body, self.spec = body, spec
        self.objects = [
            SceneObject(
                body,
                "flask",
                True,
                {
                    "object_id": spec.object_id,
                    "category": category,
                    "shape_index": shape_index,
                    "glass_seed": c.glass_seed,
                    "x_m": float(xy[0]),
                    "y_m": float(xy[1]),
                    "yaw_rad": yaw,
                },
            )
        ]

        durations = [
            rng.uniform(*c.approach_s),
            rng.uniform(*c.close_s),
            rng.uniform(*c.lift_s),
            rng.uniform(*c.feel_s),
            rng.uniform(*c.shake_s),
            c.hold_s,
        ]
        self._ends = np.cumsum(durations)  # approach, close, lift, feel, shake, hold
        self.frequency_hz = float(rng.uniform(*c.frequency_hz))
        self.duration_s = float(self._ends[-1])

        # Grasp pose: reference orientation (fingers forward, thumb up), the neck between the tip pads,
        # pinched halfway up the neck but at least 12 mm above the shoulder (or ``pinch_above_shoulder_m``
        # above it), never higher than 6 mm under the rim.
        neck_height = dict(spec.parameters)["neck_height_m"]
        rim_z = scene.rig.table_top_z_m + rim_height(spec)
        shoulder_z = rim_z - neck_height
        if c.pinch_above_shoulder_m is not None:
            pinch_z = shoulder_z + c.pinch_above_shoulder_m
        else:
            pinch_z = max(rim_z - 0.5 * neck_height, shoulder_z + 0.012)
        pinch_z = min(pinch_z, rim_z - 0.006)
        self.pinch = pinch_configuration(scene.model, mouth_radius(spec))
        # Rolled about the fingers' axis so that the neck's axis is square to the pinch axis (the
        # thumb leans towards the flask, by about 23 degrees); that also keeps the palm's lower edge
        # 4 cm under the pinch instead of 8 cm, clear of the table for the shortest flasks.
        axis = self.pinch.axis_palm
        roll = np.arctan2(-axis[1], axis[0])
        rotation = np.asarray(scene.rig.ee_reference) @ matrix_from_axis_angle([0.0, 0.0, 1.0], roll)
        self._grasp = np.eye(4)
        self._grasp[:3, :3] = rotation
        self._grasp[:3, 3] = np.array([xy[0], xy[1], pinch_z]) - rotation @ self.pinch.centre_palm_m
        self._approach_offset = -rotation @ self.pinch.jaw_palm * c.approach_m

        opened = self.pinch.joints.copy()
        opened[list(JAW_OPENING_SLOTS)] += JAW_OPENING_RAD
        hand_slots = scene.rig.hand_action_indices[THUMB_INDEX_JOINTS]
        opened = np.clip(opened, scene.rig.joint_lower[hand_slots], scene.rig.joint_upper[hand_slots])
        self._open_hand = self._hand(scene.rig, opened, c.rest_flex_rad)
        self._pinch_hand = self._hand(scene.rig, self.pinch.joints, c.rest_flex_rad)
        self._touched = np.full(3, np.inf)  # middle, ring, pinky flexion at first touch (rad)
        self._touch_flex = np.full(3, c.max_flex_rad)
        self._track = _Track()
        self._grasped = False

        q = home_configuration(scene.rig)
        q[scene.rig.hand_action_indices] = self._open_hand
        scene.reset_joints(q)  # IK from the home pose's branch
        reached = scene.teleport(self._approach_pose(0.0), q)
        # With the elbow at its limit the palm settles up to 7 mm from the planned start (seeds 0-19): the
        # approach slides in from where the palm is, so a recording's first action is its state.
        self._approach_offset = reached[:3, 3] - self._grasp[:3, 3]
        logger.debug(
            "shake: %s at (%.3f, %.3f), %.2f Hz, %.1f s",
            spec.object_id,
            xy[0],
            xy[1],
            self.frequency_hz,
            self.duration_s,
        )

    @staticmethod
    def _hand(rig: Rig, thumb_index: npt.NDArray[np.float64], flex: float) -> npt.NDArray[np.float64]:
        """Hand action (16,) rad: the seven thumb-index joints, middle-ring-pinky flexion ``flex``."""
        q = np.zeros(len(rig.hand_action_joints))
        q[THUMB_INDEX_JOINTS] = thumb_index
        q[list(SHAKING_FLEX_SLOTS)] = flex
        return q

    # -- control -----------------------------------------------------------------------------

    def _approach_pose(self, s: float) -> npt.NDArray[np.float64]:
        pose = self._grasp.copy()
        pose[:3, 3] += self._approach_offset * (1.0 - _smooth(s))
        return pose

    def command(self, t_s: float, scene: RigScene) -> Command:
        c, ends = self.config, self._ends
        if t_s < ends[0]:
            return Command(self._approach_pose(t_s / ends[0]), self._open_hand.copy())
        pose = self._grasp.copy()
        pose[2, 3] += c.lift_m * _smooth((t_s - ends[1]) / (ends[2] - ends[1]))
        # Thumb and index close past the touching pinch, so the position controllers squeeze.
        closure = (1.0 + c.squeeze) * min((t_s - ends[0]) / (ends[1] - ends[0]), 1.0)
        hand = self._open_hand + closure * (self._pinch_hand - self._open_hand)
        flex = np.full(3, c.rest_flex_rad)
        if ends[2] <= t_s < ends[3]:
            flex = self._feel(t_s, scene)
        elif ends[3] <= t_s < ends[4]:
            # Strokes between a retracted flexion and a push past the touch, starting at the push.
            reach = np.minimum(self._touch_flex + c.push_rad, c.max_flex_rad)
            back = np.maximum(self._touch_flex - c.retract_rad, c.rest_flex_rad)
            phase = 2 * np.pi * self.frequency_hz * (t_s - ends[3])
            flex = reach - (reach - back) * 0.5 * (1.0 - np.cos(phase))
        hand[list(SHAKING_FLEX_SLOTS)] = np.repeat(flex, 2)
        return Command(pose, hand)

    def _feel(self, t_s: float, scene: RigScene) -> npt.NDArray[np.float64]:
        """Curl middle, ring and pinky slowly until each touches the flask; keep the touch flexion (rad)."""
        c, ends = self.config, self._ends
        ramp = c.rest_flex_rad + (c.max_flex_rad - c.rest_flex_rad) * (t_s - ends[2]) / (ends[3] - ends[2])
        links = scene.object_contacts(self.body)
        for k, finger in enumerate(SHAKING_FINGERS):
            touching = any(scene.link_indices[name] in links for name in segment_links(finger))
            if touching and not np.isfinite(self._touched[k]):
                self._touched[k] = ramp
        self._touch_flex = np.where(np.isfinite(self._touched), self._touched, ramp)
        return self._touch_flex.copy()

    def _touching(self, scene: RigScene) -> tuple[bool, bool]:
        """Whether the thumb, and the index, touch the flask."""
        links = scene.object_contacts(self.body)
        names = {index: name for name, index in scene.link_indices.items() if index in links}
        thumb = any(n.startswith("thumb") for n in names.values())
        index = any(n.startswith("index") for n in names.values())
        return thumb, index

    # -- judging -----------------------------------------------------------------------------

    def observe(self, t_s: float, scene: RigScene) -> None:
        """Judge from the world state alone, on whatever timeline the robot follows: the flask is grasped
        once thumb and index pinch it with its bottom lifted past half of ``lift_m``."""
        thumb, index = self._touching(scene)
        base_from_flask = base_from_glass(scene.client, self.body)
        bottom = float(base_from_flask[2, 3]) - scene.rig.table_top_z_m
        if not self._grasped:
            if not (thumb and index and bottom > 0.5 * self.config.lift_m):
                return
            self._grasped = True
        track = self._track
        track.t_s.append(t_s)
        track.pinched.append(thumb and index)
        track.held.append(thumb or index)
        track.bottom_z_m.append(bottom)
        track.palm_from_flask.append(invert_pose(scene.ee_pose()) @ base_from_flask)

    def outcome(self, scene: RigScene) -> Outcome:
        """After the grasp: never released nor set down, and swinging for ``min_shake_s``; ``too_small``
        (the paper's half score) when it swung that long at half the required speed only."""
        c, track = self.config, self._track
        if not self._grasped:
            return Outcome(False, "never_grasped", 0.0, {})
        t = np.asarray(track.t_s)
        released = _run_lengths(~np.asarray(track.held), t)  # neither thumb nor index on the flask
        bottom = np.asarray(track.bottom_z_m)
        poses = np.asarray(track.palm_from_flask)
        rates = _relative_angular_speed(poses, t)
        tilt = rotation_angle_between(poses[0, :3, :3], poses[:, :3, :3])
        swinging = _swinging_s(rates, t[1:], c.window_s, c.min_swing_rms_rad_s)
        metrics = {
            "longest_release_s": float(released.max()),
            "lowest_bottom_m": float(np.min(bottom)),
            "pinched_fraction": float(np.mean(track.pinched)),
            "swing_rms_rad_s": float(np.sqrt(np.mean(rates**2))) if len(rates) else 0.0,
            "swinging_s": swinging,
            "held_s": float(t[-1] - t[0]),
            "tilt_range_deg": float(np.degrees(np.ptp(tilt))),
            "grasp_s": float(t[0]),
        }
        dropped = np.flatnonzero((released > c.max_release_s) | (bottom < c.drop_height_m))
        if dropped.size:
            drop = int(dropped[0])
            # When it fell, and how long it had swung by then: a drop after the task's swinging is
            # still a drop, but it is a different failure from one during the lift.
            metrics["dropped_s"] = float(t[drop])
            metrics["swinging_before_drop_s"] = _swinging_s(
                rates[:drop], t[1 : drop + 1], c.window_s, c.min_swing_rms_rad_s
            )
            return Outcome(False, "dropped", 0.0, metrics)
        if swinging >= c.min_shake_s:
            return Outcome(True, "shaken", 1.0, metrics)
        if _swinging_s(rates, t[1:], c.window_s, 0.5 * c.min_swing_rms_rad_s) >= c.min_shake_s:
            return Outcome(False, "too_small", 0.5, metrics)
        return Outcome(False, "not_shaken", 0.0, metrics)


def _smooth(s: float) -> float:
    """Minimum-jerk profile from 0 to 1 on s in [0, 1]."""
    s = float(np.clip(s, 0.0, 1.0))
    return s**3 * (10 - 15 * s + 6 * s**2)


def _run_lengths(flags: npt.NDArray[np.bool_], t_s: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Per sample, how long (s) ``flags`` has held since the run it is in began; 0 where it does not hold."""
    lengths, start = np.zeros(len(t_s)), None
    for i, (flag, t) in enumerate(zip(flags, t_s)):
        start = (t if start is None else start) if flag else None
        if start is not None:
            lengths[i] = t - start
    return lengths


def _relative_angular_speed(
    poses: npt.NDArray[np.float64], t_s: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Angular speed (rad/s) of the flask in the palm frame between consecutive (4, 4) poses."""
    if len(poses) < 2:
        return np.zeros(0)
    return rotation_angle_between(poses[:-1, :3, :3], poses[1:, :3, :3]) / np.diff(t_s)


def _swinging_s(
    rates: npt.NDArray[np.float64], t_s: npt.NDArray[np.float64], window_s: float, threshold: float
) -> float:
    """Longest stretch (s) over which every ``window_s`` window of the angular speed ``rates`` (at ``t_s``)
    has an RMS of at least ``threshold``: windows start at every sample, and only whole ones count."""
    if len(t_s) == 0 or t_s[-1] - t_s[0] < window_s:
        return 0.0
    squares = np.concatenate([[0.0], np.cumsum(rates**2)])
    stops = np.searchsorted(t_s, t_s + window_s)
    whole = t_s + window_s <= t_s[-1]
    starts = np.arange(len(t_s))[whole]
    rms = np.sqrt((squares[stops[whole]] - squares[starts]) / np.maximum(stops[whole] - starts, 1))
    longest, first = 0.0, None
    for i, ok in zip(starts, rms >= threshold):
        if ok and first is None:
            first = i
        if ok:
            longest = max(longest, float(t_s[i] - t_s[first]) + window_s)
        else:
            first = None
    return longest
