"""The pybullet body of a glass: a compound of convex collision pieces, loaded from a generated URDF.

pybullet treats a dynamic mesh as its convex hull, which would fill the cavity, so the collision
shape is a compound of convex pieces: stacked cylinders for the solid base (foot, stem, bottom) and
a ring of thin boxes for each band of the wall. A glass needs 26 to 340 pieces, more than the 16
children ``createCollisionShapeArray`` accepts, so the body is loaded from a generated URDF (one link,
one ``<collision>`` per piece, the revolved mesh as its visual OBJ) written to a temporary directory
that is deleted once pybullet has read it.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pybullet
import trimesh

from formats.errors import ConfigError
from transdex.geometry.transforms import invert_pose, pose_matrix, rpy_from_matrix, transform_points
from transdex.sim.glassware import (
    GLASS_DENSITY_KG_M3,
    GlassSpec,
    _clip_profile,
    glass_mesh,
    inner_radius_at,
    rim_height,
)

logger = logging.getLogger(__name__)

# Water, for the particles of the pour task.
WATER_DENSITY_KG_M3 = 1000.0
# Light blue, mostly transparent: how the glass looks in the GUI and in the TinyRenderer RGB.
GLASS_RGBA = (0.75, 0.88, 1.0, 0.3)
PARTICLE_RGBA = (0.2, 0.45, 0.95, 1.0)
# Boxes around each wall band: the polygon circumscribes the profile, 0.35 mm outside at 4.5 cm.
COLLISION_SIDES = 24
# Collision walls are at least this thick (m), growing inwards from the true outer surface, so that a
# small sphere moving at pour speeds (< 0.5 m/s, 2 mm per 240 Hz step) cannot tunnel through.
MIN_COLLISION_WALL_M = 0.003
# Douglas-Peucker tolerance (m) used to merge profile segments into collision bands.
COLLISION_PROFILE_TOLERANCE_M = 0.0008
# A wall band whose outer radius changes by more than this ratio is split, which bounds the error of
# a rectangular box standing in for a conical strip.
COLLISION_MAX_RADIUS_RATIO = 1.2
# Friction of glass against a silicone / rubber fingertip skin (dry, about 0.8) and small spinning
# and rolling friction so that a cup can be rotated in hand (the paper's rotate task).
GLASS_LATERAL_FRICTION = 0.8
GLASS_SPINNING_FRICTION = 0.001
GLASS_ROLLING_FRICTION = 0.0001
# Water particles: low friction so they flow out when the cup is tilted.
PARTICLE_LATERAL_FRICTION = 0.1
# Water does not roll: a free sphere rolls down a tilted glass, leaves the lip at ~1 m/s and flies past
# the target. Drag (pybullet's linearDamping: speed x 0.1 per second) stands in for the viscosity that
# makes a real pour leave the lip slowly; it slows a 15 cm fall by ~20 %. Pour expert, seeds 0-39:
# 25 of 40 poured, 22 without it (docs/sim/experts.md).
PARTICLE_LINEAR_DAMPING = 0.9


@dataclass(frozen=True)
class CollisionPieces:
    """Convex pieces of a glass's compound collision shape, in the object frame (metres).

    Cylinders stand along z; boxes are rotated by their URDF roll-pitch-yaw (rad).
    """

    cylinder_radii: tuple[float, ...]
    cylinder_lengths: tuple[float, ...]
    cylinder_centres_z: tuple[float, ...]
    box_half_extents: tuple[tuple[float, float, float], ...]
    box_positions: tuple[tuple[float, float, float], ...]
    box_rpy: tuple[tuple[float, float, float], ...]

    @property
    def count(self) -> int:
        """Number of convex pieces."""
        return len(self.cylinder_radii) + len(self.box_half_extents)


def _simplify(points: npt.NDArray[np.float64], tolerance: float) -> npt.NDArray[np.float64]:
    """Douglas-Peucker simplification of an (n, 2) polyline, keeping both ends."""
    keep = np.zeros(len(points), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(points) - 1)]
    while stack:
        first, last = stack.pop()
        if last - first < 2:
            continue
        chord = points[last] - points[first]
        chord /= max(np.linalg.norm(chord), 1e-12)
        rel = points[first + 1 : last] - points[first]
        distance = np.abs(rel[:, 0] * chord[1] - rel[:, 1] * chord[0])
        worst = int(np.argmax(distance))
        if distance[worst] > tolerance:
            split = first + 1 + worst
            keep[split] = True
            stack += [(first, split), (split, last)]
    return points[keep]


def _split_by_radius(points: npt.NDArray[np.float64], ratio: float) -> npt.NDArray[np.float64]:
    """Insert points so that along each segment the radius changes by at most ``ratio``."""
    out = [points[0]]
    for start, end in zip(points[:-1], points[1:]):
        pieces = int(np.ceil(np.log(max(start[0], end[0]) / min(start[0], end[0])) / np.log(ratio) - 1e-9))
        for t in np.linspace(0.0, 1.0, max(pieces, 1) + 1)[1:]:
            out.append(start + t * (end - start))
    return np.asarray(out)


def collision_pieces(spec: GlassSpec) -> CollisionPieces:
    """Decompose the glass into convex pieces: base cylinders below the floor, wall boxes above it.

    Base: the outer profile between z = 0 and the cavity floor as stacked cylinders, each inscribed
    (the smaller of its two end radii), split so that neighbours differ by at most one wall thickness
    and the top one meets the wall. Wall: the outer profile above the floor, simplified to bands,
    each a ring of ``COLLISION_SIDES`` boxes whose outer faces lie on the outer surface and whose
    thickness is max(wall, ``MIN_COLLISION_WALL_M``), grown inwards.
    """
    outer = np.asarray(spec.outer_profile, dtype=np.float64)
    thickness = max(spec.wall_thickness_m, MIN_COLLISION_WALL_M)

    base = _clip_profile(outer, 0.0, spec.cavity_floor_m)
    radii, lengths, centres = [], [], []
    for start, end in zip(base[:-1], base[1:]):
        if end[1] - start[1] <= 1e-6:
            continue
        pieces = max(1, int(np.ceil(abs(end[0] - start[0]) / thickness)))
        for t0, t1 in zip(np.linspace(0, 1, pieces + 1)[:-1], np.linspace(0, 1, pieces + 1)[1:]):
            low, high = start + t0 * (end - start), start + t1 * (end - start)
            radii.append(float(min(low[0], high[0])))
            lengths.append(float(high[1] - low[1]))
            centres.append(float(0.5 * (low[1] + high[1])))

    wall = _clip_profile(outer, spec.cavity_floor_m, rim_height(spec))
    wall = _split_by_radius(_simplify(wall, COLLISION_PROFILE_TOLERANCE_M), COLLISION_MAX_RADIUS_RATIO)
    half_extents, positions, orientations = [], [], []
    angles = 2 * np.pi * np.arange(COLLISION_SIDES) / COLLISION_SIDES
    zeros = np.zeros(COLLISION_SIDES)
    e_r = np.stack([np.cos(angles), np.sin(angles), zeros], axis=1)  # (sides, 3)
    e_phi = np.stack([-np.sin(angles), np.cos(angles), zeros], axis=1)
    e_z = np.array([0.0, 0.0, 1.0])
    for index, (start, end) in enumerate(zip(wall[:-1], wall[1:])):
        d = end - start
        length = float(np.linalg.norm(d))
        tangent = d / length
        outward = np.array([tangent[1], -tangent[0]])  # (r, z) components
        # Overlap neighbouring bands (and the base) by half a thickness; nothing above the rim.
        extend_low = 0.5 * thickness
        extend_high = 0.0 if index == len(wall) - 2 else 0.5 * thickness
        centre_rz = (
            0.5 * (start + end) - 0.5 * thickness * outward + 0.5 * (extend_high - extend_low) * tangent
        )
        half = (
            0.5 * thickness,
            float(max(start[0], end[0]) * np.tan(np.pi / COLLISION_SIDES)),
            0.5 * (length + extend_low + extend_high),
        )
        # Box axes: x = outward normal, y = circumferential, z = up the profile (right-handed).
        rotation = np.stack(
            [outward[0] * e_r + outward[1] * e_z, e_phi, tangent[0] * e_r + tangent[1] * e_z], axis=2
        )
        half_extents += [half] * COLLISION_SIDES
        positions += [tuple(row) for row in (centre_rz[0] * e_r + centre_rz[1] * e_z).tolist()]
        orientations += [tuple(row) for row in rpy_from_matrix(rotation).tolist()]
    return CollisionPieces(
        tuple(radii),
        tuple(lengths),
        tuple(centres),
        tuple(half_extents),
        tuple(positions),
        tuple(orientations),
    )


def glass_urdf(
    spec: GlassSpec, mesh_filename: str | None, mass: float | None = None, mesh: trimesh.Trimesh | None = None
) -> str:
    """URDF text of the glass: one link, its inertia at the centre of mass, one collision per piece.

    ``mesh_filename`` is the visual OBJ, relative to the URDF's folder; None leaves the visual out, for a
    world that is never rendered (pybullet then skips parsing the OBJ). ``mass`` in kg; None uses the glass
    volume x ``GLASS_DENSITY_KG_M3``, and the inertia scales with it. ``mesh`` is ``glass_mesh(spec)`` when
    the caller has it already.
    """
    mesh = glass_mesh(spec) if mesh is None else mesh
    volume_mass = float(mesh.volume * GLASS_DENSITY_KG_M3)
    mass_kg = volume_mass if mass is None else float(mass)
    # trimesh's inertia is for unit density about the centre of mass; a body of revolution has its
    # principal axes along the object axes.
    ixx, iyy, izz = np.diag(mesh.moment_inertia) * GLASS_DENSITY_KG_M3 * mass_kg / volume_mass
    com = mesh.center_mass
    rgba = " ".join(f"{v:.3f}" for v in GLASS_RGBA)
    lines = [
        f'<robot name="{spec.object_id}">',
        f'  <material name="glass"><color rgba="{rgba}"/></material>',
        '  <link name="glass">',
        f'    <inertial><origin xyz="{com[0]:.9g} {com[1]:.9g} {com[2]:.9g}"/><mass value="{mass_kg:.9g}"/>',
        f'      <inertia ixx="{ixx:.9g}" iyy="{iyy:.9g}" izz="{izz:.9g}" ixy="0" ixz="0" iyz="0"/></inertial>',
    ]
    if mesh_filename is not None:
        lines.append(
            f'    <visual><geometry><mesh filename="{mesh_filename}"/></geometry><material name="glass"/></visual>'
        )
    pieces = collision_pieces(spec)
    for radius, length, z in zip(pieces.cylinder_radii, pieces.cylinder_lengths, pieces.cylinder_centres_z):
        lines.append(
            f'    <collision><origin xyz="0 0 {z:.9g}"/>'
            f'<geometry><cylinder radius="{radius:.9g}" length="{length:.9g}"/></geometry></collision>'
        )
    for half, xyz, rpy in zip(pieces.box_half_extents, pieces.box_positions, pieces.box_rpy):
        size = " ".join(f"{2 * h:.9g}" for h in half)
        lines.append(
            f'    <collision><origin xyz="{" ".join(f"{v:.9g}" for v in xyz)}" '
            f'rpy="{" ".join(f"{v:.9g}" for v in rpy)}"/><geometry><box size="{size}"/></geometry></collision>'
        )
    lines += ["  </link>", "</robot>"]
    return "\n".join(lines) + "\n"


def create_glass_body(
    client_id: int,
    spec: GlassSpec,
    base_position: npt.ArrayLike,
    base_orientation_xyzw: npt.ArrayLike = (0.0, 0.0, 0.0, 1.0),
    mass: float | None = None,
) -> int:
    """Add the glass to a pybullet world as one rigid body and return its body id.

    Args:
        base_position: (3,) position of the object frame (bottom centre) in the world frame, m.
        base_orientation_xyzw: (4,) orientation of the object frame in the world frame.
        mass: kg; None uses the glass volume x ``GLASS_DENSITY_KG_M3``.

    The inertial frame sits at the centre of mass, so pybullet's ``getBasePositionAndOrientation``
    reports the centre of mass, not the object frame: use ``base_from_glass`` for the object pose.
    """
    with tempfile.TemporaryDirectory(prefix="transdex-glass-") as folder:
        mesh_path = Path(folder) / f"{spec.object_id}.obj"
        urdf_path = Path(folder) / f"{spec.object_id}.urdf"
        mesh = glass_mesh(spec)
        mesh.export(mesh_path)
        urdf_path.write_text(glass_urdf(spec, mesh_path.name, mass, mesh))
        # Implicit cylinders: by default the URDF importer turns them into hulls with a 1 mm margin,
        # which leaves the glass floating 1 mm above a plane.
        body = pybullet.loadURDF(
            str(urdf_path),
            basePosition=list(np.asarray(base_position, dtype=np.float64)),
            baseOrientation=list(np.asarray(base_orientation_xyzw, dtype=np.float64)),
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_IMPLICIT_CYLINDER,
            physicsClientId=client_id,
        )
    pybullet.changeDynamics(
        body,
        -1,
        lateralFriction=GLASS_LATERAL_FRICTION,
        spinningFriction=GLASS_SPINNING_FRICTION,
        rollingFriction=GLASS_ROLLING_FRICTION,
        physicsClientId=client_id,
    )
    logger.debug("%s: body %d", spec.object_id, body)
    return body


def base_from_glass(client_id: int, body_id: int) -> npt.NDArray[np.float64]:
    """(4, 4) pose of a glass's object frame (bottom centre, z up) in the pybullet world frame.

    pybullet reports the centre-of-mass frame; this removes the inertial offset set at creation.
    """
    position, orientation = pybullet.getBasePositionAndOrientation(body_id, physicsClientId=client_id)
    local_position, local_orientation = pybullet.getDynamicsInfo(body_id, -1, physicsClientId=client_id)[3:5]
    base_from_com = pose_matrix(position, orientation)
    object_from_com = pose_matrix(local_position, local_orientation)
    return base_from_com @ invert_pose(object_from_com)


def add_particles(
    client_id: int,
    glass_body: int,
    spec: GlassSpec,
    count: int,
    radius: float,
    rng: np.random.Generator,
) -> list[int]:
    """Place ``count`` small water spheres (radius m) inside the cavity of an upright glass.

    Spheres are placed without overlap in layers from the cavity floor up, each at most one radius
    above where it would rest, so they settle without gaining the speed to tunnel through the wall.
    Raises ``ConfigError`` when the cavity cannot hold them below the rim.
    """
    if count < 0:
        raise ConfigError("count", f"{count}, expected >= 0")
    if radius <= 0:
        raise ConfigError("radius", f"{radius}, expected > 0")
    thickness = max(spec.wall_thickness_m, MIN_COLLISION_WALL_M)
    rim_z = rim_height(spec)
    gap = 0.1 * radius
    centres: list[npt.NDArray[np.float64]] = []
    z = spec.cavity_floor_m + radius + gap
    while len(centres) < count and z + radius < rim_z:
        band = np.linspace(z - radius, z + radius, 5)
        # The collision wall grows inwards, so the free radius is the inner wall minus its extra.
        free = float(inner_radius_at(spec, band).min()) - (thickness - spec.wall_thickness_m) - radius - gap
        if free > 0:
            # Random sequential placement; 30 tries per sphere the layer could hold at most.
            capacity = int(((free + radius) / radius) ** 2) + 1
            layer = np.empty((0, 3))
            for _ in range(30 * capacity):
                if len(centres) + len(layer) >= count:
                    break
                rho, phi = free * np.sqrt(rng.uniform()), rng.uniform(0.0, 2 * np.pi)
                candidate = np.array([rho * np.cos(phi), rho * np.sin(phi), z])
                if np.all(np.linalg.norm(layer - candidate, axis=1) >= 2 * radius + gap):
                    layer = np.vstack([layer, candidate])
            centres += list(layer)
        z += 2 * radius + gap
    if len(centres) < count:
        raise ConfigError(
            "count",
            f"{count} particles of radius {radius} m do not fit in {spec.object_id}, "
            f"expected at most {len(centres)}",
        )
    world = transform_points(base_from_glass(client_id, glass_body), np.asarray(centres).reshape(-1, 3))
    mass = WATER_DENSITY_KG_M3 * 4.0 / 3.0 * np.pi * radius**3
    collision = pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=radius, physicsClientId=client_id)
    visual = pybullet.createVisualShape(
        pybullet.GEOM_SPHERE, radius=radius, rgbaColor=list(PARTICLE_RGBA), physicsClientId=client_id
    )
    bodies = []
    for position in world:
        body = pybullet.createMultiBody(
            mass, collision, visual, basePosition=list(position), physicsClientId=client_id
        )
        pybullet.changeDynamics(
            body,
            -1,
            lateralFriction=PARTICLE_LATERAL_FRICTION,
            rollingFriction=0.0,
            spinningFriction=0.0,
            restitution=0.0,
            linearDamping=PARTICLE_LINEAR_DAMPING,
            physicsClientId=client_id,
        )
        bodies.append(body)
    logger.debug("%s: %d particles of radius %.1f mm", spec.object_id, count, 1e3 * radius)
    return bodies
