"""Procedural transparent glassware: sampled (r, z) profiles revolved into watertight meshes.

Every glass is a body of revolution about its z axis. Its outer profile runs from the foot (z = 0) up
to the rim; the inner wall is that profile offset inwards by the wall thickness, clipped between the
cavity floor and the rim. Closing the loop through the axis and revolving it gives a watertight
thin-walled mesh (trimesh.creation.revolve). Object frame: z up along the axis, origin at the centre
of the bottom, metres.

Size ranges follow the ClearPose objects (water cups, wine cups, conical flasks, beakers, bottles)
and the paper's vases, capped so that the part a ~1.2x human hand grasps stays under about 9 cm in
diameter; docs/sim/glassware.md lists every range with its source.

The pybullet body of a glass (compound collision shape, URDF, particles) is in ``transdex.sim.glass_body``.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt
import trimesh
from scipy.interpolate import PchipInterpolator

from formats.errors import ConfigError
from transdex.config import config_from_dict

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
# Angular sections of the visual mesh: 64 keeps the facet error under 0.1 mm at 4.5 cm radius.
MESH_SECTIONS = 64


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
            raise ConfigError(
                "outer_profile", "inner wall folds over or crosses the axis, expected a thinner wall"
            )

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
        """Rebuild a spec from ``to_dict`` output; unknown, missing or wrongly typed keys raise ``ConfigError``."""
        parameters = data.get("parameters")
        if isinstance(parameters, Mapping):  # to_dict writes the pairs as an object
            data = {**data, "parameters": sorted(parameters.items())}
        return config_from_dict(cls, data, require_all=True)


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
    far = (np.linalg.norm(inside - low, axis=1) > _MIN_SEGMENT_M) & (
        np.linalg.norm(inside - high, axis=1) > _MIN_SEGMENT_M
    )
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
    profile = [
        (r_foot, 0.0),
        (r_foot, p["foot_thickness_m"]),
        (r_stem, p["foot_thickness_m"] + 0.008),
        (r_stem, stem_top),
    ]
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
    rng: np.random.Generator,
    base_m: tuple[float, float],
    height_m: tuple[float, float],
    neck_m: tuple[float, float],
    neck_height_m: tuple[float, float],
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
        (r_base, p["heel_height_m"]),
        (r_neck, height - p["neck_height_m"]),
        (r_neck, height),
    ]
    return profile, p["wall_m"], p["bottom_thickness_m"], p


def _conical_flask_narrow(
    rng: np.random.Generator,
) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
    # 100-250 mL Erlenmeyer flasks (ISO 1773 narrow neck).
    return _conical_flask(rng, (0.060, 0.085), (0.100, 0.150), (0.022, 0.030), (0.025, 0.040))


def _conical_flask_wide(
    rng: np.random.Generator,
) -> tuple[list[tuple[float, float]], float, float, dict[str, float]]:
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
        (radius, height - 0.004),
        (radius + p["rim_flare_m"], height),
    ]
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
    shoulder = [
        (
            float(r_neck + (r_body - r_neck) * 0.5 * (1 + np.cos(np.pi * ui))),
            float(shoulder_bottom + ui * p["shoulder_height_m"]),
        )
        for ui in u
    ]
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
