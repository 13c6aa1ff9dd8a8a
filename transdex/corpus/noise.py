"""Noise on the object part of the interaction cloud: what a D435 does to a transparent glass.

The paper adds noise to the object points and varies its direction, percentage and magnitude. Three
failure modes of stereo depth on glass (ClearGrasp, TransCG: nearly every transparent pixel is
missing or wrong, docs/sources.md) are modelled directly on the points, in this order:

1. Missing regions: one to three blobs of the surface read nothing. The points nearest to each blob
   centre are dropped; to keep the cloud's size n fixed, the holes are refilled with copies of the
   remaining object points, each jittered by ``refill_jitter_m`` so no two points coincide. The hole
   stays a hole; the rest of the object gets denser, as a real crop resampled to n points does.
2. View-ray offsets (the "direction"): from a random viewpoint around the object, a share of the
   points moves along its viewing ray, mostly backwards (stereo matches the background seen through
   the glass), by up to ``offset_scale_m``; every point also gets the D435's axial noise
   sigma(z) = k z^2 along its ray (0.9 mm at 0.5 m).
3. Scattered outliers: a small share of points is replaced by flying pixels, uniform in the object's
   bounding box grown by ``outlier_padding_m``.

Each variant draws its own percentages and magnitudes from the ranges of ``NoiseConfig``. Every
function takes an explicit generator and is vectorised over the points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from formats.errors import ConfigError
from transdex.sim.depth_model import D435NoiseConfig, axial_noise_std_m

FloatArray = npt.NDArray[np.float64]

# D435 depth focal length (px) at 848x480 over its 87-degree field of view.
D435_FOCAL_PX = 444.0


def _check_range(name: str, value: tuple[float, float], low: float, high: float) -> None:
    if not low <= value[0] <= value[1] <= high:
        raise ConfigError(f"noise.{name}", f"{list(value)}, expected {low} <= low <= high <= {high}")


@dataclass(frozen=True)
class NoiseConfig:
    """Ranges (low, high) each noisy variant draws from uniformly; fractions are of the object points."""

    missing_fraction: tuple[float, float] = (0.0, 0.4)  # share of points lost in holes
    missing_blobs: tuple[int, int] = (1, 3)  # number of holes (inclusive)
    refill_jitter_m: float = 0.001  # jitter of the copies that keep n fixed
    view_distance_m: tuple[float, float] = (0.3, 0.8)  # viewpoint to object centre: wrist to table camera
    offset_fraction: tuple[float, float] = (0.05, 0.5)  # share of points displaced along their ray
    offset_scale_m: tuple[float, float] = (0.002, 0.03)  # largest displacement of a variant
    behind_probability: float = 0.8  # displaced points that read too far (background) rather than too near
    outlier_fraction: tuple[float, float] = (0.0, 0.05)  # flying pixels
    outlier_padding_m: float = 0.02  # flying pixels fill the object's box grown by this much

    def __post_init__(self) -> None:
        for name in ("missing_fraction", "offset_fraction", "outlier_fraction"):
            _check_range(name, getattr(self, name), 0.0, 0.9)
        _check_range("missing_blobs", self.missing_blobs, 1, 16)
        _check_range("view_distance_m", self.view_distance_m, 0.1, 3.0)
        _check_range("offset_scale_m", self.offset_scale_m, 0.0, 0.2)
        if not 0.0 <= self.behind_probability <= 1.0:
            raise ConfigError("noise.behind_probability", f"{self.behind_probability}, expected in [0, 1]")
        if self.refill_jitter_m < 0 or self.outlier_padding_m < 0:
            raise ConfigError("noise.refill_jitter_m", "jitter and padding must be >= 0")


@dataclass(frozen=True)
class NoiseDraw:
    """The random parameters of one variant (drawn by ``draw_noise``)."""

    missing_fraction: float
    missing_blobs: int
    viewpoint: FloatArray  # (3,) m, same frame as the points
    offset_fraction: float
    offset_scale_m: float
    outlier_fraction: float


def draw_noise(config: NoiseConfig, centre: FloatArray, rng: np.random.Generator) -> NoiseDraw:
    """Draw one variant's parameters; the viewpoint is on a sphere around ``centre`` (3,) m."""
    direction = rng.standard_normal(3)
    direction /= max(float(np.linalg.norm(direction)), 1e-12)
    return NoiseDraw(
        missing_fraction=float(rng.uniform(*config.missing_fraction)),
        missing_blobs=int(rng.integers(config.missing_blobs[0], config.missing_blobs[1] + 1)),
        viewpoint=centre + direction * rng.uniform(*config.view_distance_m),
        offset_fraction=float(rng.uniform(*config.offset_fraction)),
        offset_scale_m=float(rng.uniform(*config.offset_scale_m)),
        outlier_fraction=float(rng.uniform(*config.outlier_fraction)),
    )


def missing_regions(
    points: FloatArray, fraction: float, blobs: int, jitter_m: float, rng: np.random.Generator
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """Drop ``fraction`` of ``points`` (k, 3) in ``blobs`` holes and refill to k points.

    Returns the new points (k, 3) and ``dropped`` (k,), True for the input points that fell in a hole.
    """
    count = len(points)
    lost = int(round(fraction * count))
    dropped = np.zeros(count, dtype=bool)
    if lost == 0 or count < 2:
        return points.copy(), dropped
    lost = min(lost, count - 1)
    # Split the lost points among the holes; each hole takes the points nearest its centre.
    sizes = np.diff(
        np.round(np.concatenate([[0.0], np.cumsum(rng.dirichlet(np.ones(blobs)))]) * lost)
    ).astype(int)
    tree = cKDTree(points)
    for size in sizes[sizes > 0]:
        centre = points[rng.integers(count)]
        _, nearest = tree.query(centre, k=min(count, int(size + dropped.sum())))
        nearest = np.atleast_1d(nearest)
        fresh = nearest[~dropped[nearest]][:size]
        dropped[fresh] = True
    return refill(points[~dropped], count, jitter_m, rng), dropped


def refill(points: FloatArray, count: int, jitter_m: float, rng: np.random.Generator) -> FloatArray:
    """``points`` (k, 3) followed by copies of random ones, each jittered by ``jitter_m``, up to ``count`` points."""
    copies = points[rng.integers(len(points), size=count - len(points))]
    copies = copies + rng.normal(0.0, jitter_m, copies.shape) if jitter_m > 0 else copies
    return np.concatenate([points, copies])


def view_ray_offsets(
    points: FloatArray,
    viewpoint: FloatArray,
    fraction: float,
    scale_m: float,
    behind_probability: float,
    rng: np.random.Generator,
    sensor: D435NoiseConfig = D435NoiseConfig(),
) -> FloatArray:
    """Move ``fraction`` of ``points`` (k, 3) along their rays from ``viewpoint`` by up to ``scale_m``,
    and every point by the D435 axial noise at its range; returns (k, 3)."""
    rays = points - viewpoint
    distance = np.linalg.norm(rays, axis=1, keepdims=True)
    rays = rays / np.maximum(distance, 1e-12)
    chosen = rng.uniform(size=len(points)) < fraction
    sign = np.where(rng.uniform(size=len(points)) < behind_probability, 1.0, -1.0)
    offset = chosen * sign * rng.uniform(0.0, scale_m, len(points))
    offset = offset + axial_noise_std_m(distance[:, 0], D435_FOCAL_PX, sensor) * rng.standard_normal(
        len(points)
    )
    return points + rays * offset[:, None]


def scatter_outliers(
    points: FloatArray, fraction: float, padding_m: float, rng: np.random.Generator
) -> FloatArray:
    """Replace ``fraction`` of ``points`` (k, 3) by uniform points in their padded bounding box."""
    out = points.copy()
    count = int(round(fraction * len(points)))
    if count == 0:
        return out
    low, high = points.min(axis=0) - padding_m, points.max(axis=0) + padding_m
    chosen = rng.choice(len(points), size=count, replace=False)
    out[chosen] = rng.uniform(low, high, (count, 3))
    return out


def apply_noise(
    points: FloatArray, draw: NoiseDraw, config: NoiseConfig, rng: np.random.Generator
) -> FloatArray:
    """The noisy object points (k, 3) of one variant: holes, then ray offsets, then outliers."""
    noisy, _ = missing_regions(points, draw.missing_fraction, draw.missing_blobs, config.refill_jitter_m, rng)
    noisy = view_ray_offsets(
        noisy, draw.viewpoint, draw.offset_fraction, draw.offset_scale_m, config.behind_probability, rng
    )
    return scatter_outliers(noisy, draw.outlier_fraction, config.outlier_padding_m, rng)
