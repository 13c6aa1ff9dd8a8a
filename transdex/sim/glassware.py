"""Procedural transparent glassware: sampled (r, z) profiles, watertight meshes and pybullet bodies.

Every glass is a body of revolution about its z axis. Its outer profile runs from the foot (z = 0) up
to the rim; the inner wall is that profile offset inwards by the wall thickness, clipped between the
cavity floor and the rim. Closing the loop through the axis and revolving it gives a watertight
thin-walled mesh (trimesh.creation.revolve). Object frame: z up along the axis, origin at the centre
of the bottom, metres.

Size ranges follow the ClearPose objects (water cups, wine cups, conical flasks, beakers, bottles)
and the paper's vases, capped so that the part a ~1.2x human hand grasps stays under about 9 cm in
diameter; docs/sim/glassware.md lists every range with its source.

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
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt
import pybullet
import trimesh
from scipy.interpolate import PchipInterpolator

from formats.errors import ConfigError
from transdex.geometry.transforms import invert_pose, pose_matrix, rpy_from_matrix, transform_points

logger = logging.getLogger(__name__)

GlassCategory = Literal[
    "water_cup",
    "wine_glass",
    "conical_flask_narrow",
    "conical_flask_wide",
    "beaker",
    "vase",
    "bottle",
]
CATEGORIES: tuple[GlassCategory, ...] = get_args(GlassCategory)

# Soda-lime glass density (kg/m^3); laboratory borosilicate is 2230, close enough for grasping.
GLASS_DENSITY_KG_M3 = 2500.0
# Water, for the particles of the pour task.
WATER_DENSITY_KG_M3 = 1000.0
# Light blue, mostly transparent: how the glass looks in the GUI and in the TinyRenderer RGB.
GLASS_RGBA = (0.75, 0.88, 1.0, 0.3)
PARTICLE_RGBA = (0.2, 0.45, 0.95, 1.0)
# Angular sections of the visual mesh: 64 keeps the facet error under 0.1 mm at 4.5 cm radius.
MESH_SECTIONS = 64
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


@dataclass(frozen=True)
class GlassSpec:
    """One glass: its identity and the profile that determines its geometry (metres).

    ``outer_profile`` is the outer surface as (r, z) points from the foot (first point at z = 0) to
    the rim (last point), with z non-decreasing and r > 0. The inner surface is derived from it:
    ``outer_profile`` offset inwards by ``wall_thickness_m`` between ``cavity_floor_m`` and the rim.
    ``parameters`` are the named values the sampler drew (diameters, heights, ...), kept for
    documentation and for stratifying a corpus; geometry is read from the profile only.
    """

    object_id: str  # "<category>-<shape_index:04d>", stable across runs of the same corpus seed
    category: GlassCategory
    shape_index: int
    seed: int
    outer_profile: tuple[tuple[float, float], ...]
    wall_thickness_m: float
    cavity_floor_m: float  # z of the inside bottom of the cavity
    parameters: tuple[tuple[str, float], ...] = field(default=())

    def __post_init__(self) -> None:
        if self.category not in CATEGORIES:
            raise ConfigError("category", f"{self.category!r} is not one of {', '.join(CATEGORIES)}")
        profile = np.asarray(self.outer_profile, dtype=np.float64)
        if profile.ndim != 2 or profile.shape[1] != 2 or profile.shape[0] < 2:
            raise ConfigError("outer_profile", f"shape {profile.shape}, expected (n >= 2, 2) (r, z) points")
        if not np.all(np.isfinite(profile)) or np.any(profile[:, 0] <= 0):
            raise ConfigError("outer_profile", "radius <= 0 or not finite, expected finite r > 0")
        if profile[0, 1] != 0.0 or np.any(np.diff(profile[:, 1]) < 0):
            raise ConfigError("outer_profile", "z must start at 0 and never decrease")
        if not 0 < self.wall_thickness_m < float(profile[:, 0].min()):
            raise ConfigError("wall_thickness_m", f"{self.wall_thickness_m}, expected in (0, min radius)")
        if not 0 < self.cavity_floor_m < float(profile[-1, 1]):
            raise ConfigError("cavity_floor_m", f"{self.cavity_floor_m}, expected in (0, rim height)")
        inner = inner_profile(self)
        if np.any(np.diff(inner[:, 1]) <= 0) or np.any(inner[:, 0] <= 0):
            raise ConfigError("outer_profile", "inner wall folds over or crosses the axis, expected a thinner wall")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``GlassSpec.from_dict`` inverts it exactly."""
        return {
            "object_id": self.object_id,
            "category": self.category,
            "shape_index": self.shape_index,
            "seed": self.seed,
            "outer_profile": [list(point) for point in self.outer_profile],
            "wall_thickness_m": self.wall_thickness_m,
            "cavity_floor_m": self.cavity_floor_m,
            "parameters": dict(self.parameters),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GlassSpec:
        """Rebuild a spec from ``to_dict`` output; unknown or missing keys raise ``ConfigError``."""
        expected = {"object_id", "category", "shape_index", "seed", "outer_profile", "wall_thickness_m",
                    "cavity_floor_m", "parameters"}
        unknown = sorted(set(data) - expected)
        if unknown:
            raise ConfigError(unknown[0], "unknown key in glass spec")
        missing = sorted(expected - set(data))
        if missing:
            raise ConfigError(missing[0], "missing from glass spec")
        return cls(
            object_id=str(data["object_id"]),
            category=data["category"],
            shape_index=int(data["shape_index"]),
            seed=int(data["seed"]),
            outer_profile=tuple((float(r), float(z)) for r, z in data["outer_profile"]),
            wall_thickness_m=float(data["wall_thickness_m"]),
            cavity_floor_m=float(data["cavity_floor_m"]),
            parameters=tuple(sorted((str(k), float(v)) for k, v in data["parameters"].items())),
        )


# ----------------------------------------------------------------------------------------------
# Profile geometry


# Shortest profile segment kept when a profile is cut at a height (m).
_MIN_SEGMENT_M = 3e-4


def _offset_inwards(points: npt.NDArray[np.float64], distance: float) -> npt.NDArray[np.float64]:
    """Offset an upward (r, z) polyline (n, 2) towards the material side by ``distance`` (miter joins).

    For a segment going up, the material of the wall lies on its left, at (-dz, dr).
    """
    tangents = np.diff(points, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)  # (n-1, 2)
    vertex_normals = np.empty_like(points)
    vertex_normals[0], vertex_normals[-1] = normals[0], normals[-1]
    bisectors = normals[:-1] + normals[1:]
    bisectors /= np.linalg.norm(bisectors, axis=1, keepdims=True)
    # A miter keeps the offset distance from both neighbouring segments equal to `distance`.
    miter = 1.0 / np.maximum(np.sum(bisectors * normals[1:], axis=1), 0.5)
    vertex_normals[1:-1] = bisectors * miter[:, None]
    return points + distance * vertex_normals


def _clip_profile(profile: npt.NDArray[np.float64], z_low: float, z_high: float) -> npt.NDArray[np.float64]:
    """The part of a z-monotone (r, z) polyline with z in [z_low, z_high], ends interpolated."""
    z = profile[:, 1]
    low = np.array([np.interp(z_low, z, profile[:, 0]), z_low])
    high = np.array([np.interp(z_high, z, profile[:, 0]), z_high])
    inside = profile[(z > z_low) & (z < z_high)]
    # Drop points that nearly coincide with a cut: a sliver segment would have a meaningless normal.
    far = (np.linalg.norm(inside - low, axis=1) > _MIN_SEGMENT_M) & (np.linalg.norm(inside - high, axis=1) > _MIN_SEGMENT_M)
    return np.concatenate([low[None], inside[far], high[None]])


def inner_profile(spec: GlassSpec) -> npt.NDArray[np.float64]:
    """Inner wall as (m, 2) (r, z) points from the cavity floor up to the rim, metres.

    The outer wall above the floor is offset inwards by the wall thickness; where the offset starts
    above the floor (a wine glass bowl) or ends below the rim (a narrowing mouth), the wall continues
    vertically, which is what ``np.interp`` clamping does.
    """
    outer = np.asarray(spec.outer_profile, dtype=np.float64)
    rim_z = float(outer[-1, 1])
    wall = _clip_profile(outer, spec.cavity_floor_m, rim_z)
    offset = _offset_inwards(wall, spec.wall_thickness_m)
    z = offset[:, 1]
    z_inside = z[(z > spec.cavity_floor_m + _MIN_SEGMENT_M) & (z < rim_z - _MIN_SEGMENT_M)]
    z_values = np.concatenate([[spec.cavity_floor_m], z_inside, [rim_z]])
    return np.stack([np.interp(z_values, offset[:, 1], offset[:, 0]), z_values], axis=1)


def rim_height(spec: GlassSpec) -> float:
    """Height of the rim above the bottom (m)."""
    return float(spec.outer_profile[-1][1])


def mouth_radius(spec: GlassSpec) -> float:
    """Inner radius of the opening at the rim (m)."""
    return float(inner_profile(spec)[-1, 0])


def inner_cavity_height(spec: GlassSpec) -> float:
    """Depth of the cavity, from its floor to the rim (m)."""
    return rim_height(spec) - spec.cavity_floor_m


def max_radius(spec: GlassSpec) -> float:
    """Largest outer radius (m): half the widest diameter a hand may have to span."""
    return float(max(r for r, _ in spec.outer_profile))


def inner_radius_at(spec: GlassSpec, z_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Inner wall radius (m) at heights ``z_m`` (m, object frame) between the floor and the rim."""
    inner = inner_profile(spec)
    return np.interp(np.asarray(z_m, dtype=np.float64), inner[:, 1], inner[:, 0])


# ----------------------------------------------------------------------------------------------
# Sampling


def _foot(radius: float, fillet: float) -> list[tuple[float, float]]:
    """The rounded bottom edge shared by flat-bottomed glassware: (r - f, 0) then (r, f)."""
    return [(radius - fillet, 0.0), (radius, fillet)]


def _water_cup(rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    p = {
        "top_diameter_m": rng.uniform(0.060, 0.090),
        "bottom_ratio": rng.uniform(0.75, 1.0),  # tumblers taper towards the base
        "height_m": rng.uniform(0.080, 0.120),
        "wall_m": rng.uniform(0.0020, 0.0035),
        "bottom_thickness_m": rng.uniform(0.004, 0.010),
    }
    r_top = p["top_diameter_m"] / 2
    r_bottom = r_top * p["bottom_ratio"]
    profile = _foot(r_bottom, 0.5 * p["bottom_thickness_m"]) + [(r_top, p["height_m"])]
    return profile, p["wall_m"], p["bottom_thickness_m"], p


def _wine_glass(rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    p = {
        "foot_diameter_m": rng.uniform(0.060, 0.080),
        "foot_thickness_m": rng.uniform(0.003, 0.005),
        "stem_diameter_m": rng.uniform(0.007, 0.012),
        "stem_height_m": rng.uniform(0.050, 0.090),
        "bowl_height_m": rng.uniform(0.070, 0.100),
        "bowl_diameter_m": rng.uniform(0.065, 0.085),
        "rim_ratio": rng.uniform(0.75, 0.95),
        "widest_fraction": rng.uniform(0.35, 0.60),
        "wall_m": rng.uniform(0.0012, 0.0020),
        "floor_gap_m": rng.uniform(0.005, 0.009),
    }
    r_foot, r_stem = p["foot_diameter_m"] / 2, p["stem_diameter_m"] / 2
    r_bowl = p["bowl_diameter_m"] / 2
    r_rim = r_bowl * p["rim_ratio"]
    stem_top = p["foot_thickness_m"] + p["stem_height_m"]
    profile = [(r_foot, 0.0), (r_foot, p["foot_thickness_m"]), (r_stem, p["foot_thickness_m"] + 0.008),
               (r_stem, stem_top)]
    # Quarter ellipse out to the widest point, then a parabola in to the rim: smooth at the join.
    u = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 19)[1:])
    w = p["widest_fraction"]
    below = u <= w
    radius = np.where(
        below,
        r_stem + (r_bowl - r_stem) * np.sqrt(np.clip(1 - (1 - u / w) ** 2, 0, 1)),
        r_bowl + (r_rim - r_bowl) * ((u - w) / (1 - w)) ** 2,
    )
    profile += [(float(r), float(stem_top + ui * p["bowl_height_m"])) for r, ui in zip(radius, u)]
    return profile, p["wall_m"], stem_top + p["floor_gap_m"], p


def _conical_flask(
    rng: np.random.Generator, base_m: tuple[float, float], height_m: tuple[float, float],
    neck_m: tuple[float, float], neck_height_m: tuple[float, float],
) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    p = {
        "base_diameter_m": rng.uniform(*base_m),
        "height_m": rng.uniform(*height_m),
        "neck_diameter_m": rng.uniform(*neck_m),
        "neck_height_m": rng.uniform(*neck_height_m),
        "heel_height_m": rng.uniform(0.006, 0.012),
        "wall_m": rng.uniform(0.0015, 0.0025),
        "bottom_thickness_m": rng.uniform(0.002, 0.004),
    }
    r_base, r_neck = p["base_diameter_m"] / 2, p["neck_diameter_m"] / 2
    height = p["height_m"]
    profile = _foot(r_base, 0.5 * p["bottom_thickness_m"]) + [
        (r_base, p["heel_height_m"]), (r_neck, height - p["neck_height_m"]), (r_neck, height)]
    return profile, p["wall_m"], p["bottom_thickness_m"], p


def _conical_flask_narrow(rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    # 100-250 mL Erlenmeyer flasks (ISO 1773 narrow neck).
    return _conical_flask(rng, (0.060, 0.085), (0.100, 0.150), (0.022, 0.030), (0.025, 0.040))


def _conical_flask_wide(rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    # 100-250 mL wide-neck Erlenmeyer flasks: shorter, with a 38-50 mm neck.
    return _conical_flask(rng, (0.065, 0.090), (0.090, 0.130), (0.038, 0.050), (0.015, 0.030))


def _beaker(rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    p = {
        "diameter_m": rng.uniform(0.050, 0.085),
        "height_ratio": rng.uniform(1.2, 1.5),  # Griffin low form: height about 1.3-1.4 x diameter
        "rim_flare_m": rng.uniform(0.0005, 0.002),
        "wall_m": rng.uniform(0.0015, 0.0025),
        "bottom_thickness_m": rng.uniform(0.002, 0.004),
    }
    radius = p["diameter_m"] / 2
    height = float(np.clip(p["diameter_m"] * p["height_ratio"], 0.065, 0.120))
    p["height_m"] = height
    profile = _foot(radius, 0.5 * p["bottom_thickness_m"]) + [
        (radius, height - 0.004), (radius + p["rim_flare_m"], height)]
    return profile, p["wall_m"], p["bottom_thickness_m"], p


def _vase(rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    p = {
        "max_diameter_m": rng.uniform(0.060, 0.090),
        "height_m": rng.uniform(0.120, 0.200),
        "base_ratio": rng.uniform(0.60, 0.85),
        "bulge_fraction": rng.uniform(0.25, 0.50),
        "neck_ratio": rng.uniform(0.45, 0.70),
        "neck_fraction": rng.uniform(0.70, 0.85),
        "rim_ratio": rng.uniform(1.0, 1.4),
        "wall_m": rng.uniform(0.0025, 0.0040),
        "bottom_thickness_m": rng.uniform(0.006, 0.012),
    }
    r_max, height = p["max_diameter_m"] / 2, p["height_m"]
    fillet = 0.5 * p["bottom_thickness_m"]
    r_base = r_max * p["base_ratio"]
    r_neck = r_max * p["neck_ratio"]
    knots_z = [fillet, p["bulge_fraction"] * height, p["neck_fraction"] * height, height]
    knots_r = [r_base, r_max, r_neck, min(r_neck * p["rim_ratio"], r_max)]
    # PCHIP does not overshoot its knots, so the widest point stays r_max and r stays positive.
    z = np.linspace(fillet, height, 24)
    radius = PchipInterpolator(knots_z, knots_r)(z)
    profile = [(r_base - fillet, 0.0)] + [(float(r), float(zi)) for r, zi in zip(radius, z)]
    return profile, p["wall_m"], p["bottom_thickness_m"], p


def _bottle(rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    p = {
        "body_diameter_m": rng.uniform(0.055, 0.080),
        "height_m": rng.uniform(0.120, 0.220),
        "neck_diameter_m": rng.uniform(0.020, 0.030),
        "neck_height_m": rng.uniform(0.020, 0.040),
        "shoulder_height_m": rng.uniform(0.020, 0.040),
        "wall_m": rng.uniform(0.0015, 0.0030),
        "bottom_thickness_m": rng.uniform(0.003, 0.006),
    }
    r_body, r_neck, height = p["body_diameter_m"] / 2, p["neck_diameter_m"] / 2, p["height_m"]
    shoulder_top = height - p["neck_height_m"]
    shoulder_bottom = shoulder_top - p["shoulder_height_m"]
    u = np.linspace(0.0, 1.0, 9)
    # Cosine shoulder: vertical where it meets the body and the neck.
    shoulder = [(float(r_neck + (r_body - r_neck) * 0.5 * (1 + np.cos(np.pi * ui))),
                 float(shoulder_bottom + ui * p["shoulder_height_m"])) for ui in u]
    profile = _foot(r_body, 0.5 * p["bottom_thickness_m"]) + shoulder + [(r_neck, height)]
    return profile, p["wall_m"], p["bottom_thickness_m"], p


_SAMPLERS = {
    "water_cup": _water_cup,
    "wine_glass": _wine_glass,
    "conical_flask_narrow": _conical_flask_narrow,
    "conical_flask_wide": _conical_flask_wide,
    "beaker": _beaker,
    "vase": _vase,
    "bottle": _bottle,
}


def glass_rng(category: GlassCategory, shape_index: int, seed: int) -> np.random.Generator:
    """The generator of one shape: a function of (seed, category name, shape index) only.

    The category enters through a CRC of its name, not its position in ``CATEGORIES``, so adding a
    category never changes the shapes of the others.
    """
    key = (zlib.crc32(category.encode("utf-8")), shape_index)
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=key))


def sample_glass(category: GlassCategory, shape_index: int, seed: int) -> GlassSpec:
    """Draw glass number ``shape_index`` of ``category`` for the corpus ``seed``.

    Deterministic in its three arguments, so a corpus can hold out shape indices or whole categories.
    """
    if category not in _SAMPLERS:
        raise ConfigError("category", f"{category!r} is not one of {', '.join(CATEGORIES)}")
    if shape_index < 0:
        raise ConfigError("shape_index", f"{shape_index}, expected >= 0")
    profile, wall, floor, parameters = _SAMPLERS[category](glass_rng(category, shape_index, seed))
    return GlassSpec(
        object_id=f"{category}-{shape_index:04d}",
        category=category,
        shape_index=shape_index,
        seed=seed,
        outer_profile=tuple((float(r), float(z)) for r, z in profile),
        wall_thickness_m=float(wall),
        cavity_floor_m=float(floor),
        parameters=tuple(sorted((k, float(v)) for k, v in parameters.items())),
    )


# ----------------------------------------------------------------------------------------------
# Mesh


def closed_profile(spec: GlassSpec) -> npt.NDArray[np.float64]:
    """The closed (k, 2) (r, z) loop that is revolved: axis, outer wall up, inner wall down, axis.

    Counter-clockwise in the (r, z) plane, so revolving it gives outward normals.
    """
    outer = np.asarray(spec.outer_profile, dtype=np.float64)
    inner = inner_profile(spec)[::-1]
    loop = np.concatenate([[[0.0, 0.0]], outer, inner, [[0.0, spec.cavity_floor_m]]])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(loop, axis=0), axis=1) > 1e-9])
    return loop[keep]


def glass_mesh(spec: GlassSpec, sections: int = MESH_SECTIONS) -> trimesh.Trimesh:
    """Watertight triangle mesh of the glass, metres, object frame (z up, origin at bottom centre)."""
    mesh = trimesh.creation.revolve(closed_profile(spec), sections=sections)
    assert mesh.is_watertight and mesh.volume > 0, f"{spec.object_id}: revolved mesh is not a closed volume"
    return mesh


def glass_mass_kg(spec: GlassSpec) -> float:
    """Mass of the glass (kg): mesh volume x ``GLASS_DENSITY_KG_M3``."""
    return float(glass_mesh(spec).volume * GLASS_DENSITY_KG_M3)


# ----------------------------------------------------------------------------------------------
# pybullet body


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
        rel = points[first + 1:last] - points[first]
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
    for index, (start, end) in enumerate(zip(wall[:-1], wall[1:])):
        d = end - start
        length = float(np.linalg.norm(d))
        tangent = d / length
        outward = np.array([tangent[1], -tangent[0]])  # (r, z) components
        # Overlap neighbouring bands (and the base) by half a thickness; nothing above the rim.
        extend_low = 0.5 * thickness
        extend_high = 0.0 if index == len(wall) - 2 else 0.5 * thickness
        centre_rz = 0.5 * (start + end) - 0.5 * thickness * outward + 0.5 * (extend_high - extend_low) * tangent
        half = (0.5 * thickness, float(max(start[0], end[0]) * np.tan(np.pi / COLLISION_SIDES)),
                0.5 * (length + extend_low + extend_high))
        for angle in angles:
            e_r = np.array([np.cos(angle), np.sin(angle), 0.0])
            e_phi = np.array([-np.sin(angle), np.cos(angle), 0.0])
            e_z = np.array([0.0, 0.0, 1.0])
            # Box axes: x = outward normal, y = circumferential, z = up the profile (right-handed).
            rotation = np.stack([outward[0] * e_r + outward[1] * e_z, e_phi,
                                 tangent[0] * e_r + tangent[1] * e_z], axis=1)
            half_extents.append(half)
            positions.append(tuple(float(v) for v in centre_rz[0] * e_r + centre_rz[1] * e_z))
            orientations.append(tuple(float(v) for v in rpy_from_matrix(rotation)))
    return CollisionPieces(tuple(radii), tuple(lengths), tuple(centres), tuple(half_extents),
                           tuple(positions), tuple(orientations))


def glass_urdf(spec: GlassSpec, mesh_filename: str, mass: float | None = None) -> str:
    """URDF text of the glass: one link, its inertia at the centre of mass, one collision per piece.

    ``mesh_filename`` is the visual OBJ, relative to the URDF's folder. ``mass`` in kg; None uses
    the glass volume x ``GLASS_DENSITY_KG_M3``, and the inertia scales with it.
    """
    mesh = glass_mesh(spec)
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
        f'    <visual><geometry><mesh filename="{mesh_filename}"/></geometry><material name="glass"/></visual>',
    ]
    pieces = collision_pieces(spec)
    for radius, length, z in zip(pieces.cylinder_radii, pieces.cylinder_lengths, pieces.cylinder_centres_z):
        lines.append(f'    <collision><origin xyz="0 0 {z:.9g}"/>'
                     f'<geometry><cylinder radius="{radius:.9g}" length="{length:.9g}"/></geometry></collision>')
    for half, xyz, rpy in zip(pieces.box_half_extents, pieces.box_positions, pieces.box_rpy):
        size = " ".join(f"{2 * h:.9g}" for h in half)
        lines.append(f'    <collision><origin xyz="{" ".join(f"{v:.9g}" for v in xyz)}" '
                     f'rpy="{" ".join(f"{v:.9g}" for v in rpy)}"/><geometry><box size="{size}"/></geometry></collision>')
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
        glass_mesh(spec).export(mesh_path)
        urdf_path.write_text(glass_urdf(spec, mesh_path.name, mass))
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
        body, -1,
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
        raise ConfigError("count", f"{count} particles of radius {radius} m do not fit in {spec.object_id}, "
                          f"expected at most {len(centres)}")
    world = transform_points(base_from_glass(client_id, glass_body), np.asarray(centres).reshape(-1, 3))
    mass = WATER_DENSITY_KG_M3 * 4.0 / 3.0 * np.pi * radius**3
    collision = pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=radius, physicsClientId=client_id)
    visual = pybullet.createVisualShape(pybullet.GEOM_SPHERE, radius=radius, rgbaColor=list(PARTICLE_RGBA),
                                        physicsClientId=client_id)
    bodies = []
    for position in world:
        body = pybullet.createMultiBody(mass, collision, visual, basePosition=list(position),
                                        physicsClientId=client_id)
        pybullet.changeDynamics(body, -1, lateralFriction=PARTICLE_LATERAL_FRICTION, rollingFriction=0.0,
                                spinningFriction=0.0, restitution=0.0, physicsClientId=client_id)
        bodies.append(body)
    logger.debug("%s: %d particles of radius %.1f mm", spec.object_id, count, 1e3 * radius)
    return bodies
