"""Grasp synthesis without learning: approach, close along a synergy until contact, settle, reject.

Only the hand is in the scene (paper, "Pre-training Dataset"). The grasp frame is the hand's palm
frame (x out of the palm, y towards the thumb, z towards the fingertips; ``transdex.robot.hand``):
the hand base is fixed at the pybullet origin and gravity points wherever the approach puts "down".

One attempt:

1. Approach. A side grasp holds the glass's axis across the palm (along +-y, thumb up or down) at a
   random height of its body, tilted a little; a top grasp faces the palm onto the rim (object z
   along -x). The glass is pushed out along x until the open hand clears it by a random gap.
2. Closing. Each finger follows a straight joint-space synergy from an open pose towards a fist and
   stops at its first contact. The sweep is evaluated analytically and vectorised over the whole
   synergy: the glass is a body of revolution, so the signed distance of a point is a 2-D distance
   to its (r, z) profile, and each finger segment is a few spheres along its capsule axis. No
   physics step is spent on closing (``close_by_stepping`` is the physics version, kept as the
   reference the benchmark compares against).
3. Settling. The hand's position targets go a little past contact (the squeeze), gravity is on, and
   the physics runs until the glass is at rest or lost, within a step budget.
4. Rejection: too few contact points or fingers in contact, penetration beyond a threshold, the
   object moved or turned too far, or not at rest (slipping out).

A rejected attempt is retried with the next attempt seed; the glass stays the same, so which object
a grasp holds is known before any physics runs.
"""

from __future__ import annotations

import tempfile
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pybullet
import trimesh

from formats.errors import ConfigError
from formats.rig import FINGERS, Rig
from transdex.geometry.kinematics import KinematicTree
from transdex.geometry.transforms import invert_pose, matrix_from_axis_angle, pose_matrix, quat_from_matrix
from transdex.robot.hand import HAND_JOINT_NAMES, hand_urdf, segment_links
from transdex.robot.urdf import UrdfModel, kinematic_tree, parse_urdf
from transdex.sim.glass_body import (
    GLASS_LATERAL_FRICTION,
    GLASS_ROLLING_FRICTION,
    GLASS_SPINNING_FRICTION,
    base_from_glass,
    glass_urdf,
)
from transdex.sim.glassware import GlassSpec, closed_profile, glass_mesh, rim_height

FloatArray = npt.NDArray[np.float64]
PALM = "palm"
REJECTIONS = (
    "start_collision",
    "few_fingers_closing",
    "pushed",
    "moved",
    "slipping",
    "few_contacts",
    "few_fingers",
    "penetration",
)
# Spheres along each finger segment's axis for the analytic closing (the capsule ends included).
_AXIS_SPHERES = 8
# Palmar face sample grid (along y, along z) standing in for the palm box in the analytic sweep.
_PALM_GRID = (6, 8)
GRAVITY_M_S2 = 9.81
# Beyond this margin (m) past the largest sphere, a clearance is only bounded from below.
_EXACT_MARGIN_M = 0.01
_CHECK_EVERY = 4  # settling steps between checks for a glass at rest or dropped


@dataclass(frozen=True)
class GraspConfig:
    """Approach ranges, closing synergy, physics settings and rejection thresholds."""

    top_grasp_probability: float = 0.25
    thumb_up_probability: float = 0.7  # side grasps: thumb towards the rim, as people hold a glass
    # The hand's attitude (``gravity_vector``). Side grasps: 0 holds the glass upright by friction
    # alone, which this hand's flat palm and short fingers rarely manage in simulation; tilting the
    # palm up lets the palm carry part of the weight, as a hand cradling a glass does.
    palm_up_angle_rad: tuple[float, float] = (0.9, 1.5)
    # Top grasps: gravity into the palm, tilted this much towards the fingertips (more slides the
    # glass off the palm: acceptance 2 % at 0.9-1.5 rad, 15 % at 0-0.5).
    top_tilt_rad: tuple[float, float] = (0.0, 0.5)
    height_fraction: tuple[float, float] = (0.25, 0.75)  # side grasps: palm centre height / rim height
    finger_axis_offset_m: tuple[float, float] = (0.05, 0.09)  # side: object axis position along palm z
    top_rim_offset_m: tuple[float, float] = (0.06, 0.10)  # top: rim centre position along palm z
    lateral_offset_m: tuple[float, float] = (-0.015, 0.015)  # along palm y (side) / palm y (top)
    hand_gap_m: tuple[float, float] = (
        0.0,
        0.012,
    )  # clearance between the open hand and the glass before closing
    tilt_rad: float = 0.25  # largest tilt of the glass axis away from the nominal approach axis
    thumb_open_spread_rad: tuple[float, float] = (0.0, 0.4)  # the open thumb lies near the palm plane
    thumb_spread_rad: tuple[float, float] = (1.3, 1.75)  # opposition the closing thumb swings to
    finger_spread_rad: float = 0.12  # largest spread of the other fingers
    close_scale: tuple[float, float] = (0.8, 1.0)  # the fist target, as a fraction of the flexion limits
    sweep_steps: int = 32  # synergy samples of the analytic closing
    # Position targets this far (synergy units, 0..1) past first contact. Driven on to the fist (1.0) the
    # fingers squeeze the glass out of the hand: 64 grasps, seed 0, accepted 22 % of attempts at 1.0,
    # 34 % at 0.5, 44 % at 0.2, 49 % at 0.1, with more fingers on the glass (docs/corpus.md).
    squeeze: float = 0.1
    closing_speed_rad_s: float = 1.5  # joint speed limit while settling (1 mm per step at a fingertip)
    grip_damping: float = 1.0  # pybullet damping of the glass while the fingers close (1: strongest)
    hand_friction: float = 1.0  # silicone skin of the fingers and palm
    grip_torque_nm: float = (
        0.4  # motor torque limit while settling: holds a 0.3 kg glass, no crushing through its 3 mm walls
    )
    time_step_s: float = 1.0 / 120.0  # physics settling step; stable at 120 Hz with 20 solver iterations
    grip_steps: int = 24  # steps without gravity to build the grip, as a hand closes before lifting
    max_settle_steps: int = 96  # then at most this many steps with gravity (0.8 s at 120 Hz) ...
    settled_speed_m_s: float = 0.01  # ... stopping once the glass is slower than this at two checks in a row
    solver_iterations: int = 20
    position_gain: float = 0.3
    min_contacts: int = 3
    min_fingers: int = 2  # distinct fingers (palm not counted) touching the glass after settling
    max_penetration_m: float = 0.004
    max_push_m: float = 0.05  # how far closing may push the glass before gravity is on
    # Under gravity, from the gripped pose: a glass that slides into the curled fingers and rests
    # there is held; one that moves farther is falling out (measured: held glasses settle within 4 cm).
    max_translation_m: float = 0.05
    max_rotation_rad: float = 1.0
    max_attempts: int = 64

    def __post_init__(self) -> None:
        for name in ("top_grasp_probability", "thumb_up_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"grasp.{name}", f"{getattr(self, name)}, expected in [0, 1]")
        for name in (
            "height_fraction",
            "finger_axis_offset_m",
            "top_rim_offset_m",
            "lateral_offset_m",
            "hand_gap_m",
            "thumb_open_spread_rad",
            "thumb_spread_rad",
            "close_scale",
            "palm_up_angle_rad",
            "top_tilt_rad",
        ):
            low, high = getattr(self, name)
            if not low <= high:
                raise ConfigError(f"grasp.{name}", f"{[low, high]}, expected low <= high")
        if self.sweep_steps < 2 or self.max_settle_steps < 1 or self.solver_iterations < 1:
            raise ConfigError(
                "grasp.sweep_steps", "sweep_steps >= 2, max_settle_steps >= 1, solver_iterations >= 1"
            )
        if self.time_step_s <= 0 or self.time_step_s > 0.02:
            raise ConfigError("grasp.time_step_s", f"{self.time_step_s}, expected in (0, 0.02] s")
        if self.min_fingers < 1 or self.min_fingers > len(FINGERS):
            raise ConfigError("grasp.min_fingers", f"{self.min_fingers}, expected 1..{len(FINGERS)}")
        if self.max_attempts < 1:
            raise ConfigError("grasp.max_attempts", f"{self.max_attempts}, expected >= 1")


# ----------------------------------------------------------------------------------------------
# Hand


@dataclass(frozen=True)
class HandModel:
    """The generated hand alone: URDF, hand-only kinematic tree (palm at the root) and joint limits.

    Joint vectors are (16,) or (F, 16) in ``HAND_JOINT_NAMES`` order, rad; poses are palm-frame.
    """

    urdf_text: str
    urdf: UrdfModel
    tree: KinematicTree
    lower: FloatArray
    upper: FloatArray
    link_finger: tuple[str, ...]  # per tree link: its finger, or "palm" for the palm and knuckles' base

    @classmethod
    def from_rig(cls, rig: Rig) -> HandModel:
        """Generate the rig's hand URDF and its kinematic tree."""
        if rig.hand.generator is None:
            raise ConfigError("rig.hand", "the corpus needs the generated hand (hand.urdf: generated)")
        limits = {name: (lo, hi) for name, lo, hi in rig.joints}
        text = hand_urdf(rig.hand.generator, limits)
        model = parse_urdf(text, rig.source_path.with_name("generated-hand.urdf"))
        tree = _hand_tree(model)
        lower = np.array([limits[name][0] for name in HAND_JOINT_NAMES])
        upper = np.array([limits[name][1] for name in HAND_JOINT_NAMES])
        finger_of = {
            link: finger for finger in FINGERS for link in (*segment_links(finger), f"{finger}_knuckle")
        }
        return cls(
            text, model, tree, lower, upper, tuple(finger_of.get(name, PALM) for name in tree.link_names)
        )

    def link_poses(self, q: npt.ArrayLike) -> FloatArray:
        """Palm-frame poses (F, L, 4, 4) of the hand's links for q (F, 16) rad."""
        return self.tree.link_poses(q)


def _hand_tree(model: UrdfModel) -> KinematicTree:
    return kinematic_tree(model.root, model.joints, HAND_JOINT_NAMES)


@dataclass(frozen=True)
class ClearanceSpheres:
    """Spheres standing in for the hand in the analytic sweep: centres (K, 3) in the frames of
    links ``link`` (K,) (tree indices), radii (K,) m, and the finger index (K,) (-1 for the palm)."""

    centres: FloatArray
    link: npt.NDArray[np.int64]
    radius: FloatArray
    finger: npt.NDArray[np.int64]

    @classmethod
    def from_hand(cls, hand: HandModel, rig: Rig) -> ClearanceSpheres:
        """Capsule-axis spheres (radius + tactile module) per segment, palmar-face points for the palm."""
        generator = rig.hand.generator
        centres, links, radii, fingers = [], [], [], []
        for f, dims in enumerate(generator.fingers):
            for name, length in zip(segment_links(dims.finger), dims.segment_lengths_m):
                z = np.linspace(-0.5 * dims.radius_m, length + 0.8 * dims.radius_m, _AXIS_SPHERES)
                centres.append(np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1))
                links.append(np.full(len(z), hand.tree.link_index(name)))
                # Capsule plus the tactile module's proud face: 1-4 mm short of pybullet's contact.
                radii.append(np.full(len(z), dims.radius_m + generator.pad_proud_m))
                fingers.append(np.full(len(z), f))
        thickness, width, length = (float(v) for v in generator.palm_size_m)
        y, z = np.meshgrid(
            np.linspace(-width / 2, width / 2, _PALM_GRID[0]), np.linspace(0, length, _PALM_GRID[1])
        )
        palm = np.stack([np.full(y.size, thickness / 2), y.ravel(), z.ravel()], axis=1)
        centres.append(palm)
        links.append(np.full(len(palm), hand.tree.link_index(PALM)))
        radii.append(np.zeros(len(palm)))
        fingers.append(np.full(len(palm), -1))
        return cls(
            np.concatenate(centres), np.concatenate(links), np.concatenate(radii), np.concatenate(fingers)
        )

    def subset(self, mask: npt.NDArray[np.bool_]) -> ClearanceSpheres:
        """The spheres selected by ``mask`` (K,)."""
        return ClearanceSpheres(self.centres[mask], self.link[mask], self.radius[mask], self.finger[mask])


# ----------------------------------------------------------------------------------------------
# Object distance


@dataclass(frozen=True)
class ProfileDistance:
    """Signed distance to a glass (negative inside the material), from its closed (r, z) profile."""

    start: FloatArray  # (S, 2) segment starts, axis segments left out
    end: FloatArray  # (S, 2)
    loop: FloatArray  # (k, 2) the closed profile, for the inside test
    reach: float  # widest radius + height (m): no point of the glass is farther from a point of its axis

    @classmethod
    def from_spec(cls, spec: GlassSpec) -> ProfileDistance:
        """Segments of ``closed_profile(spec)``, skipping those on the axis (r = 0), which are no surface."""
        loop = closed_profile(spec)
        start, end = loop, np.roll(loop, -1, axis=0)
        surface = ~((start[:, 0] < 1e-9) & (end[:, 0] < 1e-9))
        return cls(start[surface], end[surface], loop, float(loop[:, 0].max() + loop[:, 1].max()))

    def __call__(self, points: FloatArray, exact_within: float = np.inf) -> FloatArray:
        """Signed distance (P,) m of object-frame points (P, 3).

        Points farther than ``exact_within`` from the glass's bounding cylinder get that cylinder's
        distance instead, a lower bound (>= ``exact_within``) that costs no per-segment work: most
        of a closing sweep is far from the glass.
        """
        r, z = np.hypot(points[:, 0], points[:, 1]), points[:, 2]
        out = np.maximum.reduce([r - self.loop[:, 0].max(), -z, z - self.loop[:, 1].max()])
        near = np.flatnonzero(out < exact_within)
        r, z = r[near, None], z[near, None]  # (N, 1)
        seg_r, seg_z = self.end[:, 0] - self.start[:, 0], self.end[:, 1] - self.start[:, 1]  # (S,)
        rel_r, rel_z = r - self.start[:, 0], z - self.start[:, 1]  # (N, S)
        t = np.clip((rel_r * seg_r + rel_z * seg_z) / np.maximum(seg_r**2 + seg_z**2, 1e-18), 0.0, 1.0)
        distance = np.sqrt(np.min((rel_r - t * seg_r) ** 2 + (rel_z - t * seg_z) ** 2, axis=1))
        # Crossing number of a ray towards +r in the (r, z) plane.
        a, b = self.loop, np.roll(self.loop, -1, axis=0)
        straddle = (a[:, 1] > z) != (b[:, 1] > z)
        with np.errstate(divide="ignore", invalid="ignore"):
            r_cross = a[:, 0] + (z - a[:, 1]) * ((b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1]))
        inside = np.count_nonzero(straddle & (r_cross > r), axis=1) % 2 == 1
        out[near] = np.where(inside, -distance, distance)
        return out


# ----------------------------------------------------------------------------------------------
# Approach and closing


@dataclass(frozen=True)
class Approach:
    """One attempt's start: where the glass is, how the hand opens and towards which fist it closes."""

    kind: str  # "side" or "top"
    palm_from_object: FloatArray  # (4, 4)
    q_open: FloatArray  # (16,) rad
    q_close: FloatArray  # (16,) rad


def _random_rotation_about(axis: FloatArray, angle: float) -> FloatArray:
    return matrix_from_axis_angle(axis, np.array([angle]))[0]


def sample_approach(
    spec: GlassSpec, hand: HandModel, config: GraspConfig, rng: np.random.Generator
) -> Approach:
    """Draw an approach pose and synergy (before the gap is enforced, see ``place_against_hand``)."""
    height = rim_height(spec)
    top = bool(rng.uniform() < config.top_grasp_probability)
    if top:
        axis = np.array([-1.0, 0.0, 0.0])  # object z: palm faces the rim
        centre = np.array([0.0, rng.uniform(*config.lateral_offset_m), rng.uniform(*config.top_rim_offset_m)])
        anchor_z = height
    else:
        sign = 1.0 if rng.uniform() < config.thumb_up_probability else -1.0
        axis = np.array([0.0, sign, 0.0])
        centre = np.array(
            [0.0, rng.uniform(*config.lateral_offset_m), rng.uniform(*config.finger_axis_offset_m)]
        )
        anchor_z = rng.uniform(*config.height_fraction) * height
    # Tilt the axis by up to tilt_rad about a random direction perpendicular to it, then spin the
    # glass about its own axis (its facets and collision boxes are not exactly round).
    perpendicular = np.cross(axis, rng.standard_normal(3))
    perpendicular /= max(float(np.linalg.norm(perpendicular)), 1e-12)
    tilt = _random_rotation_about(perpendicular, rng.uniform(0.0, config.tilt_rad))
    z_axis = tilt @ axis
    helper = np.array([0.0, 0.0, 1.0]) if abs(z_axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x_axis = np.cross(helper, z_axis)
    x_axis /= np.linalg.norm(x_axis)
    rotation = np.stack([x_axis, np.cross(z_axis, x_axis), z_axis], axis=1)
    rotation = rotation @ _random_rotation_about(np.array([0.0, 0.0, 1.0]), rng.uniform(0.0, 2 * np.pi))
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = centre - rotation[:, 2] * anchor_z

    q_open = np.zeros(len(HAND_JOINT_NAMES))
    q_close = np.zeros(len(HAND_JOINT_NAMES))
    spread = rng.uniform(*config.thumb_spread_rad)
    scale = rng.uniform(*config.close_scale, len(HAND_JOINT_NAMES))
    for i, name in enumerate(HAND_JOINT_NAMES):
        if name == "thumb_cmc_spread":
            q_open[i], q_close[i] = rng.uniform(*config.thumb_open_spread_rad), spread
        elif name.endswith("_spread"):
            q_open[i] = q_close[i] = rng.uniform(-config.finger_spread_rad, config.finger_spread_rad)
        elif name.startswith("thumb_"):
            # The generated thumb opposes through its spread joint; its positive flexion curls it
            # behind the palm, so it closes towards its lower (extension) limits.
            q_open[i] = rng.uniform(0.0, 0.1)
            q_close[i] = scale[i] * hand.lower[i]
        else:
            q_open[i] = rng.uniform(0.0, 0.15)
            q_close[i] = scale[i] * hand.upper[i]
    q_open = np.clip(q_open, hand.lower, hand.upper)
    return Approach("top" if top else "side", pose, q_open, np.clip(q_close, hand.lower, hand.upper))


def _clearance(
    spheres: ClearanceSpheres, poses: FloatArray, object_from_palm: FloatArray, distance: ProfileDistance
) -> FloatArray:
    """Clearance (F, K) m of every sphere to the glass for link poses (F, L, 4, 4).

    Exact up to ``_EXACT_MARGIN_M``; beyond it a lower bound, which is all a sweep needs there.
    """
    link_poses = poses[:, spheres.link]  # (F, K, 4, 4)
    centres = np.einsum("fkij,kj->fki", link_poses[..., :3, :3], spheres.centres) + link_poses[..., :3, 3]
    frames = centres.shape[0]
    local = centres.reshape(-1, 3) @ object_from_palm[:3, :3].T + object_from_palm[:3, 3]
    exact_within = float(spheres.radius.max()) + _EXACT_MARGIN_M
    return distance(local, exact_within).reshape(frames, -1) - spheres.radius


def place_against_hand(
    approach: Approach, hand: HandModel, spheres: ClearanceSpheres, distance: ProfileDistance, gap_m: float
) -> Approach:
    """Slide the glass along the palm normal until the open hand (palm and fingers) clears it by ``gap_m``.

    Clearing the palm alone left a third of the attempts with a slightly flexed open finger already
    inside the glass (rejected as ``start_collision``).
    """
    poses = hand.link_poses(approach.q_open[None])
    pose = approach.palm_from_object.copy()
    # Start beyond the hand's highest point along x by the glass's reach, then slide back by the
    # clearance minus the gap: moving by less than the distance never penetrates, so the iteration
    # approaches the gap from outside.
    top = float(
        (
            np.einsum("kij,kj->ki", poses[0, spheres.link, :3, :3], spheres.centres)[:, 0]
            + poses[0, spheres.link, 0, 3]
            + spheres.radius
        ).max()
    )
    pose[0, 3] = top + distance.reach + gap_m
    for _ in range(8):
        clearance = float(_clearance(spheres, poses, invert_pose(pose), distance).min())
        pose[0, 3] -= clearance - gap_m
    return Approach(approach.kind, pose, approach.q_open, approach.q_close)


def close_fingers(
    approach: Approach,
    hand: HandModel,
    spheres: ClearanceSpheres,
    distance: ProfileDistance,
    config: GraspConfig,
) -> tuple[FloatArray, npt.NDArray[np.bool_]] | None:
    """Close each finger along the synergy until its first contact.

    Returns the synergy parameter (5,) in [0, 1] per finger and which fingers touched, or None when
    the open hand already intersects the glass.
    """
    t = np.linspace(0.0, 1.0, config.sweep_steps)
    q = approach.q_open + t[:, None] * (approach.q_close - approach.q_open)  # (T, 16)
    poses, object_from_palm = hand.link_poses(q), invert_pose(approach.palm_from_object)
    # The palm does not move along the synergy: only the open hand's palm is checked.
    fingers = spheres.subset(spheres.finger >= 0)
    clearance = _clearance(fingers, poses, object_from_palm, distance)  # (T, K)
    palm = _clearance(spheres.subset(spheres.finger < 0), poses[:1], object_from_palm, distance)
    if min(clearance[0].min(), palm.min()) < 0.0:
        return None
    stop = np.ones(len(FINGERS))
    touched = np.zeros(len(FINGERS), dtype=bool)
    for f in range(len(FINGERS)):
        finger = clearance[:, fingers.finger == f].min(axis=1)  # (T,)
        hits = np.flatnonzero(finger <= 0.0)
        if len(hits):
            i = int(hits[0])
            # Linear interpolation of the zero crossing between the last free and first touching sample.
            stop[f] = t[i - 1] + (t[i] - t[i - 1]) * finger[i - 1] / (finger[i - 1] - finger[i])
            touched[f] = True
    return stop, touched


def synergy_joints(approach: Approach, stop: FloatArray) -> FloatArray:
    """Hand joints (16,) with each finger at its own synergy parameter ``stop`` (5,)."""
    t = np.array([stop[FINGERS.index(name.split("_")[0])] for name in HAND_JOINT_NAMES])
    return approach.q_open + t * (approach.q_close - approach.q_open)


# ----------------------------------------------------------------------------------------------
# Physics


@dataclass(frozen=True)
class Grasp:
    """An accepted grasp. Poses and points are in the grasp (palm) frame, metres."""

    spec: GlassSpec
    kind: str  # "side" or "top"
    q_hand: FloatArray  # (16,) rad after settling, HAND_JOINT_NAMES order
    palm_from_object: FloatArray  # (4, 4) object frame (bottom centre, z up) after settling
    gravity: FloatArray  # (3,) m/s^2 in the palm frame
    contacts: int
    fingers_in_contact: tuple[str, ...]  # sorted, FINGERS names (and "palm" when it touches)
    penetration_m: float  # deepest penetration after settling (>= 0)
    translation_m: float  # object motion during settling
    attempts: int  # attempts it took, this one included


@dataclass
class AttemptStats:
    """Counts of attempts and rejections by reason, and seconds spent in physics."""

    attempts: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {reason: 0 for reason in REJECTIONS})
    physics_s: float = 0.0

    def add(self, other: AttemptStats) -> None:
        """Accumulate ``other`` into this."""
        self.attempts += other.attempts
        self.accepted += other.accepted
        self.physics_s += other.physics_s
        for reason, count in other.rejected.items():
            self.rejected[reason] += count


class GraspSimulator:
    """One pybullet DIRECT client with the hand fixed at the origin, reused for many grasps.

    Use as a context manager (``with GraspSimulator(hand, config) as sim``); ``reset()`` restores a
    canonical world (empty but for the hand) so that what follows depends on nothing simulated before,
    whatever ran in this client earlier. Glass URDFs are generated once per shape into a private
    temporary folder and kept, bounded by ``cache_size``. ``visuals=False`` leaves the glass's visual mesh
    out, for a world that is never rendered: writing and parsing the OBJ cost more per glass than its
    collision shapes, and visual shapes do not touch the dynamics.
    """

    def __init__(self, hand: HandModel, config: GraspConfig, cache_size: int = 512, visuals: bool = True):
        self.hand = hand
        self.config = config
        self.cache_size = cache_size
        self.visuals = visuals
        self.client = -1
        self._folder: tempfile.TemporaryDirectory[str] | None = None
        self._urdfs: OrderedDict[str, Path] = OrderedDict()
        self.hand_body = -1
        self.object_body = -1
        self._object_from_com = np.eye(4)
        self.joint_index = np.zeros(len(HAND_JOINT_NAMES), dtype=np.int64)
        self.link_finger: dict[int, str] = {}

    def __enter__(self) -> GraspSimulator:
        self.client = pybullet.connect(pybullet.DIRECT)
        self._folder = tempfile.TemporaryDirectory(prefix="transdex-corpus-")
        (Path(self._folder.name) / "hand.urdf").write_text(self.hand.urdf_text)
        self.reset()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client >= 0:
            pybullet.disconnect(physicsClientId=self.client)
            self.client = -1
        if self._folder is not None:
            self._folder.cleanup()
            self._folder = None

    def reset(self) -> None:
        """Empty the world and load the hand: the canonical state every chunk of grasps starts from."""
        c = self.client
        pybullet.resetSimulation(physicsClientId=c)
        # Deterministic pair order: with it the same calls give the same bytes in any process.
        pybullet.setPhysicsEngineParameter(
            fixedTimeStep=self.config.time_step_s,
            numSolverIterations=self.config.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self.hand_body = pybullet.loadURDF(
            str(Path(self._folder.name) / "hand.urdf"), useFixedBase=True, physicsClientId=c
        )
        names = [
            pybullet.getJointInfo(self.hand_body, j, physicsClientId=c)[1].decode()
            for j in range(pybullet.getNumJoints(self.hand_body, physicsClientId=c))
        ]
        self.joint_index = np.array([names.index(name) for name in HAND_JOINT_NAMES], dtype=np.int64)
        self.link_finger = {-1: PALM}
        for j in range(len(names)):
            link = pybullet.getJointInfo(self.hand_body, j, physicsClientId=c)[12].decode()
            self.link_finger[j] = self.hand.link_finger[self.hand.tree.link_index(link)]
        for link in range(-1, len(names)):
            pybullet.changeDynamics(
                self.hand_body, link, lateralFriction=self.config.hand_friction, physicsClientId=c
            )
        self.object_body = -1

    def glass_urdf_path(self, spec: GlassSpec, mesh: trimesh.Trimesh | None = None) -> Path:
        """The cached URDF (and visual OBJ) of ``spec``, written on first use from ``mesh``
        (``glass_mesh(spec)``, built here when not given)."""
        key = f"{spec.object_id}-{spec.seed}"
        if key in self._urdfs:
            self._urdfs.move_to_end(key)
            return self._urdfs[key]
        folder = Path(self._folder.name)
        mesh = glass_mesh(spec) if mesh is None else mesh
        mesh_path = folder / f"{key}.obj"
        if self.visuals:
            mesh.export(mesh_path)
        path = folder / f"{key}.urdf"
        path.write_text(glass_urdf(spec, mesh_path.name if self.visuals else None, mesh=mesh))
        self._urdfs[key] = path
        while len(self._urdfs) > self.cache_size:
            _, old = self._urdfs.popitem(last=False)
            old.unlink()
            old.with_suffix(".obj").unlink(missing_ok=True)
        return path

    def load_object(self, spec: GlassSpec, mesh: trimesh.Trimesh | None = None) -> None:
        """Replace the glass in the world by a freshly loaded ``spec`` (``mesh``: its ``glass_mesh``, if
        the caller has it), out of the way until ``pose_object``."""
        c = self.client
        if self.object_body >= 0:
            pybullet.removeBody(self.object_body, physicsClientId=c)
        self.object_body = pybullet.loadURDF(
            str(self.glass_urdf_path(spec, mesh)),
            basePosition=[0.0, 0.0, 10.0],
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_IMPLICIT_CYLINDER,
            physicsClientId=c,
        )
        pybullet.changeDynamics(
            self.object_body,
            -1,
            lateralFriction=GLASS_LATERAL_FRICTION,
            spinningFriction=GLASS_SPINNING_FRICTION,
            rollingFriction=GLASS_ROLLING_FRICTION,
            physicsClientId=c,
        )
        position, orientation = pybullet.getDynamicsInfo(self.object_body, -1, physicsClientId=c)[3:5]
        self._object_from_com = pose_matrix(position, orientation)

    def pose_object(self, palm_from_object: FloatArray) -> None:
        """Put the loaded glass at ``palm_from_object`` (4, 4), at rest: one body serves every attempt
        on a glass, 2.5 ms of URDF loading saved per attempt."""
        c = self.client
        palm_from_com = palm_from_object @ self._object_from_com
        pybullet.resetBasePositionAndOrientation(
            self.object_body,
            list(palm_from_com[:3, 3]),
            list(quat_from_matrix(palm_from_com[:3, :3])),
            physicsClientId=c,
        )
        pybullet.resetBaseVelocity(self.object_body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=c)

    def set_hand(self, q: FloatArray, target: FloatArray) -> None:
        """Put the hand joints at ``q`` (16,) at rest and drive them towards ``target`` (16,)."""
        c = self.client
        for j, value in zip(self.joint_index, q):
            pybullet.resetJointState(self.hand_body, int(j), float(value), 0.0, physicsClientId=c)
        for j, value in zip(self.joint_index, target):
            # A speed limit keeps a closing finger under a millimetre per step, so it cannot tunnel
            # through the glass's 3 mm collision wall.
            pybullet.setJointMotorControl2(
                self.hand_body,
                int(j),
                pybullet.POSITION_CONTROL,
                targetPosition=float(value),
                force=self.config.grip_torque_nm,
                positionGain=self.config.position_gain,
                maxVelocity=self.config.closing_speed_rad_s,
                physicsClientId=c,
            )

    def hand_joints(self) -> FloatArray:
        """Current hand joint angles (16,) rad."""
        states = pybullet.getJointStates(
            self.hand_body, [int(j) for j in self.joint_index], physicsClientId=self.client
        )
        return np.array([s[0] for s in states])

    def object_pose(self) -> FloatArray:
        """(4, 4) pose of the glass's object frame in the palm (world) frame."""
        return base_from_glass(self.client, self.object_body)

    def contacts(self) -> tuple[int, tuple[str, ...], float]:
        """(contact points, sorted parts touching, deepest penetration m >= 0) between hand and glass."""
        points = pybullet.getContactPoints(self.hand_body, self.object_body, physicsClientId=self.client)
        parts = tuple(sorted({self.link_finger[p[3]] for p in points}))
        depth = max([0.0] + [-p[8] for p in points])
        return len(points), parts, depth

    def settle(
        self,
        palm_from_object: FloatArray,
        q_start: FloatArray,
        q_target: FloatArray,
        gravity: FloatArray,
        early_exit: bool = True,
    ) -> tuple[FloatArray, FloatArray, bool]:
        """Pose the loaded glass and the hand, close for ``grip_steps`` without gravity, then step under
        ``gravity`` (3,) m/s^2 until the glass is at rest, lost (moved beyond ``max_translation_m``) or
        ``max_settle_steps`` ran out (always, without ``early_exit``). Returns the gripped and final
        object poses (4, 4) and whether it came to rest."""
        c, config = self.client, self.config
        self.pose_object(palm_from_object)
        self.set_hand(q_start, q_target)
        pybullet.setGravity(0.0, 0.0, 0.0, physicsClientId=c)
        # While the fingers close the glass is heavily damped, so they conform around it instead of
        # squeezing it out like a pip; the damping is lifted before gravity is switched on.
        pybullet.changeDynamics(
            self.object_body,
            -1,
            linearDamping=config.grip_damping,
            angularDamping=config.grip_damping,
            physicsClientId=c,
        )
        for _ in range(config.grip_steps):
            pybullet.stepSimulation(physicsClientId=c)
        gripped = self.object_pose()
        start = np.array(pybullet.getBasePositionAndOrientation(self.object_body, physicsClientId=c)[0])
        pybullet.changeDynamics(
            self.object_body, -1, linearDamping=0.04, angularDamping=0.04, physicsClientId=c
        )
        pybullet.setGravity(*[float(v) for v in gravity], physicsClientId=c)
        calm = 0
        for step in range(1, config.max_settle_steps + 1):
            pybullet.stepSimulation(physicsClientId=c)
            if step % _CHECK_EVERY and step < config.max_settle_steps:
                continue
            # Most grasps come to rest or drop within 30-60 steps (benchmarks/gen_pretrain.py); two calm
            # checks in a row tell rest from the turning point of a bounce.
            position = pybullet.getBasePositionAndOrientation(self.object_body, physicsClientId=c)[0]
            if early_exit and np.linalg.norm(np.array(position) - start) > config.max_translation_m:
                return gripped, self.object_pose(), False
            speed = np.linalg.norm(pybullet.getBaseVelocity(self.object_body, physicsClientId=c)[0])
            calm = calm + 1 if speed < config.settled_speed_m_s else 0
            if early_exit and calm == 2:
                return gripped, self.object_pose(), True
        return gripped, self.object_pose(), calm > 0


def judge(
    sim: GraspSimulator,
    start_pose: FloatArray,
    gripped_pose: FloatArray,
    final_pose: FloatArray,
    at_rest: bool,
    config: GraspConfig,
) -> tuple[str | None, tuple[int, tuple[str, ...], float, float]]:
    """The rejection reason (None: accepted) and (contacts, parts, penetration, translation) of a settled grasp.

    Closing may push the glass (up to ``max_push_m``); under gravity it must then come to rest: the
    translation and rotation limits apply from the gripped pose to the final one.
    """
    contacts, parts, depth = sim.contacts()
    pushed = float(np.linalg.norm(gripped_pose[:3, 3] - start_pose[:3, 3]))
    translation = float(np.linalg.norm(final_pose[:3, 3] - gripped_pose[:3, 3]))
    relative = gripped_pose[:3, :3].T @ final_pose[:3, :3]
    rotation = float(np.arccos(np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0)))
    fingers = [p for p in parts if p != PALM]
    reason = None
    if pushed > config.max_push_m:
        reason = "pushed"
    elif translation > config.max_translation_m or rotation > config.max_rotation_rad:
        reason = "moved"
    elif not at_rest:
        reason = "slipping"
    elif contacts < config.min_contacts:
        reason = "few_contacts"
    elif len(fingers) < config.min_fingers:
        reason = "few_fingers"
    elif depth > config.max_penetration_m:
        reason = "penetration"
    return reason, (contacts, parts, depth, translation)


def gravity_vector(approach: Approach, tilt: float) -> FloatArray:
    """Gravity (3,) m/s^2 in the palm frame, from "down" tilted by ``tilt`` (rad) into the palm and
    towards the curled fingertips, which then cradle the glass like a hook.

    "Down" runs down the glass's axis for a side grasp (0: the glass upright; pi/2: it lies in the
    upturned palm), and into the palm for a top grasp: hanging from fingers on its rim, a glass
    falls out whatever the grip (none of 40 attempts held), so the hand holds it from below.
    """
    down = -approach.palm_from_object[:3, 2] if approach.kind == "side" else np.array([-1.0, 0.0, 0.0])
    cradle = np.array([-1.0, 0.0, 1.0])
    cradle = cradle - down * float(cradle @ down)
    cradle /= max(float(np.linalg.norm(cradle)), 1e-12)
    return GRAVITY_M_S2 * (np.cos(tilt) * down + np.sin(tilt) * cradle)


def attempt_rng(seed: int, grasp_index: int, attempt: int, redraw: int = 0) -> np.random.Generator:
    """Generator of one attempt: child (grasp_index, 1, redraw, attempt) of ``SeedSequence(seed)``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(grasp_index, 1, redraw, attempt)))


def synthesize_grasp(
    sim: GraspSimulator,
    spheres: ClearanceSpheres,
    spec: GlassSpec,
    seed: int,
    grasp_index: int,
    stats: AttemptStats | None = None,
    stepping: bool = False,
    redraw: int = 0,
    mesh: trimesh.Trimesh | None = None,
) -> Grasp:
    """The first accepted attempt of grasp ``grasp_index`` on ``spec``; a function of (seed, index, spec).

    ``stepping`` closes the fingers with physics steps (``close_by_stepping``), the slow reference;
    ``redraw`` numbers the glass tried for this grasp (its attempts use their own seeds); ``mesh`` is
    the glass's ``glass_mesh(spec)`` when the caller built it already (the corpus samples it too).
    Raises ``ConfigError`` when ``max_attempts`` attempts are all rejected.
    """
    config, hand = sim.config, sim.hand
    stats = stats if stats is not None else AttemptStats()
    distance = ProfileDistance.from_spec(spec)
    sim.load_object(spec, mesh)
    for attempt in range(config.max_attempts):
        rng = attempt_rng(seed, grasp_index, attempt, redraw)
        stats.attempts += 1
        approach = sample_approach(spec, hand, config, rng)
        approach = place_against_hand(approach, hand, spheres, distance, rng.uniform(*config.hand_gap_m))
        tilt = config.palm_up_angle_rad if approach.kind == "side" else config.top_tilt_rad
        gravity = gravity_vector(approach, rng.uniform(*tilt))
        began = time.perf_counter()
        if stepping:
            closed = close_by_stepping(sim, approach)
            if closed is None:
                stats.rejected["start_collision"] += 1
                stats.physics_s += time.perf_counter() - began
                continue
            stop, touched = closed
        else:
            closed = close_fingers(approach, hand, spheres, distance, config)
            if closed is None:
                stats.rejected["start_collision"] += 1
                continue
            stop, touched = closed
        if touched.sum() < config.min_fingers:
            stats.rejected["few_fingers_closing"] += 1
            stats.physics_s += time.perf_counter() - began if stepping else 0.0
            continue
        q_start = synergy_joints(approach, stop)
        q_target = synergy_joints(approach, np.minimum(stop + config.squeeze, 1.0))
        # The reference runs every settling step, the "full settling" the fast path cuts short.
        gripped, final, at_rest = sim.settle(
            approach.palm_from_object, q_start, q_target, gravity, early_exit=not stepping
        )
        reason, (contacts, parts, depth, translation) = judge(
            sim, approach.palm_from_object, gripped, final, at_rest, config
        )
        q_final = sim.hand_joints()
        stats.physics_s += time.perf_counter() - began
        if reason is not None:
            stats.rejected[reason] += 1
            continue
        stats.accepted += 1
        return Grasp(
            spec, approach.kind, q_final, final, gravity, contacts, parts, depth, translation, attempt + 1
        )
    raise ConfigError(
        "grasp.max_attempts",
        f"grasp {grasp_index} on {spec.object_id}: no accepted grasp in {config.max_attempts} attempts",
    )


def close_by_stepping(
    sim: GraspSimulator, approach: Approach, steps: int = 240
) -> tuple[FloatArray, npt.NDArray[np.bool_]] | None:
    """Reference closing with physics: the synergy target advances every step, without gravity, and
    a finger stops (holds its current target) at its first contact. Same output as ``close_fingers``."""
    c = sim.client
    sim.pose_object(approach.palm_from_object)
    pybullet.setGravity(0.0, 0.0, 0.0, physicsClientId=c)
    pybullet.changeDynamics(
        sim.object_body,
        -1,
        linearDamping=sim.config.grip_damping,
        angularDamping=sim.config.grip_damping,
        physicsClientId=c,
    )
    sim.set_hand(approach.q_open, approach.q_open)
    pybullet.performCollisionDetection(physicsClientId=c)
    if pybullet.getContactPoints(sim.hand_body, sim.object_body, physicsClientId=c):
        return None
    stop = np.zeros(len(FINGERS))
    touched = np.zeros(len(FINGERS), dtype=bool)
    joint_finger = np.array([FINGERS.index(name.split("_")[0]) for name in HAND_JOINT_NAMES])
    for step in range(1, steps + 1):
        stop = np.where(touched, stop, step / steps)
        q_target = approach.q_open + stop[joint_finger] * (approach.q_close - approach.q_open)
        pybullet.setJointMotorControlArray(
            sim.hand_body,
            [int(j) for j in sim.joint_index],
            pybullet.POSITION_CONTROL,
            targetPositions=[float(v) for v in q_target],
            forces=[sim.config.grip_torque_nm] * len(q_target),
            physicsClientId=c,
        )
        pybullet.stepSimulation(physicsClientId=c)
        for point in pybullet.getContactPoints(sim.hand_body, sim.object_body, physicsClientId=c):
            part = sim.link_finger[point[3]]
            if part != PALM:
                touched[FINGERS.index(part)] = True
    return stop, touched
