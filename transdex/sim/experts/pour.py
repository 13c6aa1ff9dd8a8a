"""The pour expert: side-grasp a glass of water, carry it over a measuring cup, tilt and pour.

Phases (each duration jittered): approach from a ready pose beside the glass, reach in with the palm
facing it, close the fingers along a synergy (each finger stops at its first contact, then its target
moves on towards the fist, which sets the grip force), lift, carry the glass over the target container, tilt about the fingers'
axis (the iiwa's joint 7, palm z) around the lip the water leaves by, hold while the particles
fall, and turn back upright. While tilted the arm keeps moving the lip, as the glass actually lies in
hand, to where its flow lands in the target (closed-loop aim). The expert reads privileged state
(glass pose, contacts) to plan, as a teleoperator looks at the scene; its commands are EE targets and
hand joint targets only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet

from formats.errors import ConfigError
from transdex.geometry.transforms import (
    invert_pose,
    matrix_from_axis_angle,
    quat_from_matrix,
    tilt_from_vertical,
    transform_points,
)
from transdex.sim.experts.base import Command, Outcome, SceneObject
from transdex.sim.glass_body import add_particles, base_from_glass, create_glass_body
from transdex.sim.glassware import GlassSpec, inner_radius_at, mouth_radius, rim_height, sample_glass
from transdex.sim.scene import RigScene, SceneConfig, home_configuration

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
PHASES = ("wait", "approach", "reach", "close", "lift", "carry", "tilt", "pour", "return")
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
GLASS_DRAWS = (
    100  # glasses drawn before giving up on min_rim_height_m (about 70 % of water cups and beakers pass)
)


@dataclass(frozen=True)
class PourConfig:
    """Randomisation ranges, the grasp, the pour and the success thresholds of the pour task."""

    categories: tuple[str, ...] = ("water_cup", "beaker")
    shape_indices: int = 10000  # shape_index drawn from [0, shape_indices) of sample_glass
    # The palm stays 8.5 cm up (min_palm_height_m), so the grip sits 57-71 mm up the glass and the thumb
    # above it: on lower glasses it rides over the rim. Glasses under 90 mm poured 12 of 25 (seeds 0-79).
    min_rim_height_m: float = 0.09
    glass_seed: int = 0  # sample_glass's corpus seed: the shapes of corpus 0
    glass_xy_m: tuple[float, float] = (0.6, 0.0)  # nominal glass position (docs/rig.md)
    position_jitter_m: float = 0.03
    approach_yaw_rad: float = 0.15  # the hand comes in up to this far off the -y direction
    target_offset_y_m: tuple[float, float] = (0.17, 0.21)  # target container beside the glass, +y
    target_offset_x_m: tuple[float, float] = (-0.03, 0.03)
    target_radius_m: tuple[float, float] = (0.05, 0.065)  # a wide measuring cup
    target_height_m: tuple[float, float] = (0.07, 0.09)
    target_wall_m: float = 0.004
    target_floor_m: float = 0.012  # thick, so that falling 5 mm spheres cannot tunnel through it
    glass_friction: float = 1.2  # glassware's 0.8 lets 3 of 8 test grasps slide out during the lift; 1.2 none
    opaque_probability: float = 0.5
    particles: tuple[int, int] = (10, 20)
    particle_radius_m: float = 0.005
    phase_s: tuple[float, ...] = (0.2, 0.8, 0.6, 0.8, 0.9, 1.2, 1.3, 1.3, 0.8)  # per PHASES, nominal
    phase_jitter: float = 0.15  # each phase lasts its nominal time x U(1 - j, 1 + j)
    end_margin_s: float = 0.3  # after the return: the outcome is judged at rest
    palm_half_thickness_m: float = 0.016  # palm_size_m[0] / 2 of the default rig
    palm_gap_m: tuple[float, float] = (0.008, 0.012)  # palm surface to glass before closing
    near_edge_m: tuple[float, float] = (
        0.045,
        0.055,
    )  # palm z of the glass's wrist-side edge, on the palm's mid-line
    pitch_rad: tuple[float, float] = (
        0.2,
        0.3,
    )  # fingers point down this much: the iiwa's wrist stays off the table
    grasp_height_fraction: tuple[float, float] = (0.5, 0.6)
    min_palm_height_m: float = (
        0.085  # lower, and the iiwa's joint-6 housing (~9 cm below the flange axis) hits the table
    )
    ready_back_m: float = 0.08  # ready pose: this far out along -palm normal, and up
    ready_up_m: float = 0.05
    reach_back_m: float = 0.03
    hand_open: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0) + (0.0, 0.0, 0.0) * 4
    hand_close: tuple[float, ...] = (1.5, -0.35, -0.2, 0.0) + (0.0, 1.6, 1.6) * 4
    squeeze: float = 1.0  # synergy units past first contact, the fist: 0.15 lifted 0 of 8 glasses; 0.5 poured 1 of 10, 1.0 4 of 10
    lift_clearance_m: float = 0.03  # glass bottom above the target's rim while carrying
    # 115-126 degrees: the mouth 25-36 deg below horizontal, so the spheres run out. Friction anchors keep most
    # grips there (without them 9 of 20 glasses slid out); at 100-109 deg the steadied glasses poured too little.
    tilt_rad: tuple[float, float] = (2.0, 2.2)
    quick_tilt_rad: float = 1.0  # turned in the first third of the tilt; the water stays in until ~70 degrees
    pour_drop_m: float = (
        0.7  # fraction of the glass's depth below its lip that the lip descends while tilting
    )
    flow_lead_m: float = 0.05  # the lip is held this far short of the target's centre, against the flow
    # Closed-loop aim while tilted: the glass still turns a little in hand, so once its axis is this far from
    # vertical the arm moves the lip, by this fraction of its error per tick, to where its flow lands in the target.
    aim_from_rad: float = 1.05
    aim_gain: float = 0.1
    aim_max_m: float = 0.06
    # Success (paper): the water in the measuring cup, the glass held without slipping or dropping.
    min_poured_fraction: float = 0.6
    max_slip_m: float = 0.03
    min_glass_height_m: float = 0.01  # glass bottom above the table at the end
    max_contact_loss_s: float = 0.1
    knocked_over_rad: float = 0.8  # an ungrasped glass tilted this far (46 deg) was knocked over


def _smooth(u: float) -> float:
    """Minimum-jerk profile on [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def _translate(pose: FloatArray, offset: npt.ArrayLike) -> FloatArray:
    out = pose.copy()
    out[:3, 3] += offset
    return out


def _rotate_about(pose: FloatArray, pivot: FloatArray, axis: FloatArray, angle: float) -> FloatArray:
    """``pose`` rotated by ``angle`` rad about the world line through ``pivot`` along ``axis``."""
    turn = np.eye(4)
    turn[:3, :3] = matrix_from_axis_angle(axis, angle)
    turn[:3, 3] = pivot - turn[:3, :3] @ pivot
    return turn @ pose


def sample_target(rng: np.random.Generator, config: PourConfig, index: int) -> GlassSpec:
    """A wide straight-walled measuring cup (the target container)."""
    radius = rng.uniform(*config.target_radius_m)
    height = rng.uniform(*config.target_height_m)
    fillet = 0.5 * config.target_floor_m
    return GlassSpec(
        object_id=f"measuring_cup-{index:04d}",
        category="beaker",
        shape_index=index,
        seed=config.glass_seed,
        outer_profile=((radius - fillet, 0.0), (radius, fillet), (radius, height)),
        wall_thickness_m=config.target_wall_m,
        cavity_floor_m=config.target_floor_m,
        parameters=(("diameter_m", 2 * radius), ("height_m", height)),
    )


def inside_container(
    spec: GlassSpec, base_from_container: FloatArray, points: FloatArray
) -> npt.NDArray[np.bool_]:
    """Which world points (n, 3) lie in the container's cavity: above its floor, below its rim,
    within its inner radius."""
    local = transform_points(invert_pose(base_from_container), points)
    z = local[:, 2]
    in_height = (z > spec.cavity_floor_m) & (z < rim_height(spec))
    radius = inner_radius_at(spec, np.clip(z, spec.cavity_floor_m, rim_height(spec)))
    return in_height & (np.linalg.norm(local[:, :2], axis=1) < radius)


# Holding a glass upside down takes a firmer grip than shaking or rotating does, static contacts
# (friction anchors) so that it does not creep out of the hand under its steady weight, and a solver
# that keeps the fingers out of the glass: at 60 iterations the gripping pads sink 12-19 mm into it
# and push the water through its floor (docs/sim/experts.md, eighth round).
POUR_SCENE = SceneConfig(hand_force_n=10.0, finger_friction=2.0, friction_anchor=True, solver_iterations=200)


class PourExpert:
    """Scripted teleoperator of the paper's pouring task."""

    task = "pour"

    def __init__(self, config: PourConfig = PourConfig()):
        self.config = config
        self.duration_s = float(sum(config.phase_s) + config.end_margin_s)
        self.objects: list[SceneObject] = []
        self.scene_config = POUR_SCENE

    # -- set-up ------------------------------------------------------------------------------

    def setup(self, scene: RigScene, rng: np.random.Generator) -> None:
        c = self.config
        client = scene.client
        self.spec = self._sample_glass(rng)
        self.rim = self._revolved(
            np.array([[mouth_radius(self.spec), rim_height(self.spec)]])
        )  # object frame
        jitter = rng.uniform(-c.position_jitter_m, c.position_jitter_m, size=2)
        glass_xy = np.asarray(c.glass_xy_m) + jitter
        yaw = rng.uniform(-np.pi, np.pi)
        self.glass = create_glass_body(
            client, self.spec, [*glass_xy, 0.0], quat_from_matrix(matrix_from_axis_angle([0, 0, 1], yaw))
        )
        pybullet.changeDynamics(
            self.glass,
            -1,
            lateralFriction=c.glass_friction,
            frictionAnchor=int(self.scene_config.friction_anchor),
            physicsClientId=client,
        )
        self.target_spec = sample_target(rng, c, int(rng.integers(c.shape_indices)))
        target_xy = glass_xy + [rng.uniform(*c.target_offset_x_m), rng.uniform(*c.target_offset_y_m)]
        self.target = create_glass_body(client, self.target_spec, [*target_xy, 0.0])
        opaque = bool(rng.uniform() < c.opaque_probability)
        if opaque:
            pybullet.changeVisualShape(
                self.target, -1, rgbaColor=[0.92, 0.92, 0.88, 1.0], physicsClientId=client
            )
        count = int(rng.integers(c.particles[0], c.particles[1] + 1))
        self.particles = add_particles(client, self.glass, self.spec, count, c.particle_radius_m, rng)
        self.objects = [
            SceneObject(
                self.glass,
                "glass",
                True,
                {
                    "object_id": self.spec.object_id,
                    "category": self.spec.category,
                    "shape_index": self.spec.shape_index,
                    "yaw_rad": float(yaw),
                },
            ),
            SceneObject(
                self.target,
                "target",
                not opaque,
                {
                    "object_id": self.target_spec.object_id,
                    "opaque": opaque,
                    **dict(self.target_spec.parameters),
                },
            ),
        ]
        durations = np.asarray(c.phase_s) * rng.uniform(
            1 - c.phase_jitter, 1 + c.phase_jitter, size=len(PHASES)
        )
        self.phase_end = dict(zip(PHASES, np.cumsum(durations)))
        self.duration_s = float(self.phase_end["return"] + c.end_margin_s)
        self._plan_grasp(scene, glass_xy, rng)
        self.tilt = rng.uniform(*c.tilt_rad)
        self._start_robot(scene)
        # Let the glass and the water settle on the table before the episode starts.
        scene.step(int(0.3 / scene.config.time_step_s))
        self._reset_tracking(scene)
        logger.debug(
            "pour: %s, %d particles, target %s, tilt %.0f deg",
            self.spec.object_id,
            count,
            self.target_spec.object_id,
            np.degrees(self.tilt),
        )

    def _sample_glass(self, rng: np.random.Generator) -> GlassSpec:
        """A random glass of the task's categories that is at least ``min_rim_height_m`` tall."""
        c = self.config
        for _ in range(GLASS_DRAWS):
            spec = sample_glass(
                str(rng.choice(c.categories)), int(rng.integers(c.shape_indices)), c.glass_seed
            )
            if rim_height(spec) >= c.min_rim_height_m:
                return spec
        raise ConfigError(
            "min_rim_height_m",
            f"no {'/'.join(c.categories)} of {GLASS_DRAWS} drawn is {c.min_rim_height_m} m tall",
        )

    def _plan_grasp(self, scene: RigScene, glass_xy: FloatArray, rng: np.random.Generator) -> None:
        """Grasp, reach and ready EE poses: palm facing the glass, fingers pitched down, glass axis past the thumb."""
        c = self.config
        yaw = rng.uniform(-c.approach_yaw_rad, c.approach_yaw_rad)
        pitch = rng.uniform(*c.pitch_rad)
        rotation = (
            matrix_from_axis_angle([0, 0, 1], yaw)
            @ matrix_from_axis_angle([0, 1, 0], pitch)
            @ scene.rig.ee_reference
        )
        normal, fingers = rotation[:, 0], rotation[:, 2]
        gap = rng.uniform(*c.palm_gap_m)
        radius = self._radius_at(0.55 * rim_height(self.spec))
        depth = rng.uniform(*c.near_edge_m) + radius / np.cos(pitch)
        height = max(
            rng.uniform(*c.grasp_height_fraction) * rim_height(self.spec),
            c.min_palm_height_m - depth * np.sin(pitch),
        )
        radius = self._radius_at(height)
        axis_point = np.array([*glass_xy, height])
        self.grasp_height_m = height
        grasp = np.eye(4)
        grasp[:3, :3] = rotation
        grasp[:3, 3] = axis_point - normal * (c.palm_half_thickness_m + gap + radius) - fingers * depth
        self.base_from_grasp = grasp
        self.base_from_reach = _translate(grasp, -normal * c.reach_back_m)
        self.base_from_ready = _translate(grasp, -normal * c.ready_back_m + [0, 0, c.ready_up_m])
        self.tilt_axis = np.array([fingers[0], fingers[1], 0.0]) / np.linalg.norm(fingers[:2])

    def _radius_at(self, z_m: float) -> float:
        """Outer radius (m) of the glass at height ``z_m`` (object frame)."""
        profile = np.asarray(self.spec.outer_profile)
        return float(np.interp(z_m, profile[:, 1], profile[:, 0]))

    def _start_robot(self, scene: RigScene) -> None:
        """Put the arm at the ready pose (IK from the home pose's branch, which leaves joint 7 room to tilt)."""
        q = home_configuration(scene.rig)
        q[scene.rig.hand_action_indices] = self.config.hand_open
        scene.teleport(self.base_from_ready, q)

    def _reset_tracking(self, scene: RigScene) -> None:
        self.stop = np.zeros(len(FINGERS))  # synergy parameter per finger, 0 open .. 1 closed
        self.touched = np.zeros(len(FINGERS), dtype=bool)
        self.ee_from_glass: FloatArray | None = None  # the plan's grasp, measured at the end of the lift
        self.gripped_at: FloatArray | None = (
            None  # the judge's: palm-from-glass when the glass was first lifted
        )
        self.aim_offset = np.zeros(3)  # closed-loop correction of the EE position while tilted
        self.last_t = 0.0
        self.max_slip_m = 0.0
        self.contact_lost_s = 0.0
        self.dropped = False
        self.knocked_over = False
        self.max_tilt_rad = 0.0
        self.glass_z0 = float(base_from_glass(scene.client, self.glass)[2, 3])
        self.target_xy_start = base_from_glass(scene.client, self.target)[:2, 3].copy()
        self.finger_of_link = {
            scene.link_indices[name]: FINGERS.index(name.split("_")[0])
            for name in scene.link_indices
            if name.split("_")[0] in FINGERS and name.split("_")[1] in ("proximal", "distal")
        }

    # -- control -----------------------------------------------------------------------------

    def _phase(self, t: float) -> tuple[str, float]:
        start = 0.0
        for name in PHASES:
            end = self.phase_end[name]
            if t < end:
                return name, (t - start) / (end - start)
            start = end
        return "done", 1.0

    def _hand(self, synergy: npt.ArrayLike) -> FloatArray:
        open_, close = np.asarray(self.config.hand_open), np.asarray(self.config.hand_close)
        per_joint = np.repeat(np.asarray(synergy), [4, 3, 3, 3, 3])
        return open_ + per_joint * (close - open_)

    def command(self, t_s: float, scene: RigScene) -> Command:
        phase, u = self._phase(t_s)
        s = _smooth(u)
        if phase in ("wait", "approach", "reach"):
            hand = self._hand(np.zeros(len(FINGERS)))
            if phase == "wait":
                ee = self.base_from_ready
            else:
                start, end = (
                    (self.base_from_ready, self.base_from_reach)
                    if phase == "approach"
                    else (self.base_from_reach, self.base_from_grasp)
                )
                ee = _translate(start, s * (end[:3, 3] - start[:3, 3]))
            return Command(ee, hand)
        if phase == "close":
            self._close_step(scene, u)
            return Command(self.base_from_grasp, self._hand(self._grip(min(1.0, max(0.0, 5.0 * u - 4.0)))))
        hand = self._hand(self._grip())
        lifted = _translate(self.base_from_grasp, [0, 0, self._lift_height()])
        if phase == "lift":
            return Command(_translate(self.base_from_grasp, [0, 0, s * self._lift_height()]), hand)
        if self.ee_from_glass is None:
            self._plan_pour(scene, lifted)
        if phase == "carry":
            return Command(_translate(lifted, s * (self.base_from_pour[:3, 3] - lifted[:3, 3])), hand)
        angle = {"tilt": self._tilt_angle(u), "pour": self.tilt, "return": (1.0 - s) * self.tilt}.get(
            phase, 0.0
        )
        drop = {"tilt": _smooth(min(1.0, 1.5 * u)), "pour": 1.0, "return": 1.0 - s}.get(
            phase, 0.0
        ) * self.drop_m
        pivot = self.pivot - [0, 0, drop]
        if phase in ("tilt", "pour"):
            self._aim(scene)
        ee = _rotate_about(_translate(self.base_from_pour, [0, 0, -drop]), pivot, self.tilt_axis, angle)
        return Command(_translate(ee, self.aim_offset), hand)

    def _aim(self, scene: RigScene) -> None:
        """Move the lip (the rim's lowest point, as the glass lies in hand now) towards where its flow,
        along the glass's actual mouth direction, lands in the target's centre."""
        c = self.config
        glass = base_from_glass(scene.client, self.glass)
        if tilt_from_vertical(glass) < c.aim_from_rad:
            return
        rim = transform_points(glass, self.rim)
        lip = rim[int(np.argmin(rim[:, 2]))]
        error = self._lip_goal(self.target_xy0, glass[:3, 2]) - lip[:2]
        self.aim_offset[:2] = np.clip(self.aim_offset[:2] + c.aim_gain * error, -c.aim_max_m, c.aim_max_m)

    def _lip_goal(self, target_xy: FloatArray, mouth: FloatArray) -> FloatArray:
        """Where the lip goes (xy) so that water leaving it along the glass's mouth direction ``mouth`` (3,)
        lands on ``target_xy``: short of it by the carry of that flow."""
        flow = mouth[:2] / max(float(np.linalg.norm(mouth[:2])), 1e-9)
        return target_xy - self.config.flow_lead_m * flow

    def _tilt_angle(self, u: float) -> float:
        """Tilt (rad) at fraction ``u`` of the tilt phase: quickly to where the water is about to flow, then
        slowly, so that it trickles out over the lip instead of being flung."""
        quick = min(self.config.quick_tilt_rad, self.tilt)
        return quick * _smooth(u / 0.35) + (self.tilt - quick) * _smooth((u - 0.35) / 0.65)

    def _close_step(self, scene: RigScene, u: float) -> None:
        """Advance each open finger along the synergy; freeze it at its first contact with the glass."""
        for link in scene.object_contacts(self.glass):
            finger = self.finger_of_link.get(link)
            if finger is not None:
                self.touched[finger] = True
        self.stop = np.where(self.touched, self.stop, min(1.0, 1.25 * u))

    def _grip(self, squeeze: float = 1.0) -> FloatArray:
        """Synergy per finger: where it stopped, plus the squeeze (ramped in over the last fifth of the close)."""
        return np.minimum(1.0, self.stop + squeeze * self.config.squeeze * self.touched)

    def _lift_height(self) -> float:
        """EE rise (m) that takes the glass's lowest point above the target's rim, with a margin for its tilt in hand."""
        return rim_height(self.target_spec) + self.config.lift_clearance_m + 0.04

    def _revolved(self, points_rz: FloatArray) -> FloatArray:
        """Object-frame points (n * 16, 3) of (r, z) profile points revolved about the glass axis."""
        angles = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
        r, z = points_rz[:, :1], points_rz[:, 1:]
        return np.stack(
            [r * np.cos(angles), r * np.sin(angles), np.broadcast_to(z, r.shape * np.array([1, 16]))], axis=-1
        ).reshape(-1, 3)

    def _plan_pour(self, scene: RigScene, lifted: FloatArray) -> None:
        """Fix the grasp as measured now, and the pose over the target: the lip the water will leave by
        (the rim point lowest once tilted) above the target's centre, the whole glass above its rim."""
        c = self.config
        glass = base_from_glass(scene.client, self.glass)
        self.ee_from_glass = invert_pose(scene.ee_pose()) @ glass
        base_from_glass_lifted = lifted @ self.ee_from_glass
        rim_world = transform_points(base_from_glass_lifted, self.rim)
        tilted = rim_world @ matrix_from_axis_angle(self.tilt_axis, self.tilt).T
        lip = rim_world[int(np.argmin(tilted[:, 2]))]
        # The water rolls out along the tilted glass's axis: aim the lip short of the centre by the carry of that flow.
        mouth = matrix_from_axis_angle(self.tilt_axis, self.tilt) @ base_from_glass_lifted[:3, 2]
        hull = transform_points(base_from_glass_lifted, self._revolved(np.asarray(self.spec.outer_profile)))
        target = base_from_glass(scene.client, self.target)[:3, 3]
        lowest = hull[:, 2].min() - lip[2]  # lowest point of the glass relative to the lip (< 0)
        aim = self._lip_goal(target[:2], mouth)
        self.pivot = np.array([aim[0], aim[1], rim_height(self.target_spec) + c.lift_clearance_m - lowest])
        self.target_xy0 = target[:2].copy()
        self.base_from_pour = _translate(lifted, self.pivot - lip)
        self.drop_m = c.pour_drop_m * (-lowest)

    # -- judging -----------------------------------------------------------------------------

    def observe(self, t_s: float, scene: RigScene) -> None:
        """Judge from the world state alone, on whatever timeline the robot follows: the glass is grasped
        once it is in the hand and lifted past half the lift; from then on it must not slip or leave the hand."""
        c = self.config
        dt = t_s - self.last_t
        self.last_t = t_s
        glass = base_from_glass(scene.client, self.glass)
        in_hand = bool(scene.object_contacts(self.glass))
        palm_from_glass = invert_pose(scene.ee_pose()) @ glass
        if self.gripped_at is None:
            if in_hand and glass[2, 3] - self.glass_z0 > 0.5 * self._lift_height():
                self.gripped_at = palm_from_glass
            elif tilt_from_vertical(glass) > c.knocked_over_rad:
                self.knocked_over = True
            return
        # Slip: how far the gripped section of the glass (its axis at the grasp height) moved on the palm.
        gripped = np.array([0.0, 0.0, self.grasp_height_m, 1.0])
        moved = (palm_from_glass @ gripped - self.gripped_at @ gripped)[:3]
        self.max_slip_m = max(self.max_slip_m, float(np.linalg.norm(moved)))
        self.contact_lost_s = 0.0 if in_hand else self.contact_lost_s + dt
        if self.contact_lost_s > c.max_contact_loss_s or self.max_slip_m > c.max_slip_m:
            self.dropped = True
        self.max_tilt_rad = max(self.max_tilt_rad, tilt_from_vertical(glass))

    def outcome(self, scene: RigScene) -> Outcome:
        """Where the water is at the end: at least ``min_poured_fraction`` in the target, with the glass
        still held; ``timeout`` when most of it is still in the glass."""
        c = self.config
        positions = np.array(
            [
                pybullet.getBasePositionAndOrientation(b, physicsClientId=scene.client)[0]
                for b in self.particles
            ]
        )
        glass = base_from_glass(scene.client, self.glass)
        inside = inside_container(self.target_spec, base_from_glass(scene.client, self.target), positions)
        fraction = float(inside.mean()) if len(inside) else 0.0
        kept = float(inside_container(self.spec, glass, positions).mean()) if len(inside) else 0.0
        held = bool(scene.object_contacts(self.glass)) and float(glass[2, 3]) > c.min_glass_height_m
        metrics = {
            "poured_fraction": fraction,
            "kept_fraction": kept,
            "particles": float(len(inside)),
            "max_slip_m": self.max_slip_m,
            "max_tilt_deg": float(np.degrees(self.max_tilt_rad)),
            "glass_height_m": float(glass[2, 3]),
            "target_moved_m": float(
                np.linalg.norm(base_from_glass(scene.client, self.target)[:2, 3] - self.target_xy_start)
            ),
        }
        if self.gripped_at is None:
            reason = "knocked_over" if self.knocked_over else "never_grasped"
        elif self.dropped or not held:
            reason = "dropped"
        elif fraction >= c.min_poured_fraction:
            reason = "poured"
        elif kept > 1.0 - c.min_poured_fraction:
            reason = "timeout"
        else:
            reason = "spilled"
        success = reason == "poured"
        return Outcome(success, reason, 1.0 if success else 0.0, metrics)
