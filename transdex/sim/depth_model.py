"""RealSense D435 depth noise and transparent-surface corruption of rendered depth; glass tint of RGB.

A render gives the ideal depth of the glass surface. A real D435 sees it very differently: stereo
matching fails on the glass (holes), matches the background through it (depth behind the glass),
and loses the silhouette (edge dropout). ClearGrasp and TransCG treat nearly every transparent pixel
as missing or wrong; ``severity`` moves between an ideal opaque glass (0) and that (1).

Every random draw comes from the ``rng`` argument, so one generator state gives one frame exactly.
numpy and scipy.ndimage only; a 640x480 frame takes a few milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from formats.errors import ConfigError


@dataclass(frozen=True)
class D435NoiseConfig:
    """Stereo depth noise and valid range of an Intel RealSense D435."""

    # RMS error sigma(z) = z^2 * subpixel / (focal_px * baseline): Intel's depth-quality whitepaper
    # ("Tuning depth cameras for best performance"); 0.08 is its typical subpixel accuracy.
    subpixel: float = 0.08
    baseline_m: float = 0.050  # D435 stereo baseline (datasheet)
    min_range_m: float = 0.1  # closer than this the D435 returns nothing (datasheet min-Z at low res)
    max_range_m: float = 3.0  # beyond this a table-top rig gets too little signal; reported as 0

    def __post_init__(self) -> None:
        if self.subpixel < 0 or self.baseline_m <= 0:
            raise ConfigError(
                "subpixel", f"subpixel {self.subpixel}, baseline {self.baseline_m} m, expected >= 0 and > 0"
            )
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(
                "min_range_m", f"{self.min_range_m} .. {self.max_range_m} m, expected 0 <= min < max"
            )


@dataclass(frozen=True)
class TransparentCorruptionConfig:
    """How depth fails on transparent pixels; fractions are of the glass pixels at severity 1.

    Pixel sizes are for a 640-pixel-wide image and scale with the width.
    """

    # Share of glass pixels corrupted at severity s is s * corrupt_fraction: ClearGrasp / TransCG
    # treat all transparent pixels as wrong (docs/sources.md), so 1.0.
    corrupt_fraction: float = 1.0
    # Of the corrupted pixels, the share that read nothing; the rest read a wrong depth. Real D435
    # frames of glassware show both in similar amounts (ClearGrasp Fig. 2, TransCG Fig. 1).
    hole_share: float = 0.5
    # Smoothing (px) of the random field whose level sets make the blobs: holes several pixels
    # across, as stereo matching fails over a whole correlation window (7-9 px) and beyond.
    blob_sigma_px: float = 4.0
    # Silhouette band (px) lost at severity 1: disparity fails where the window straddles the edge.
    edge_width_px: float = 3.0
    # Largest lateral shift (px, severity 1) of the background seen through the glass: refraction in
    # a 2-3 mm wall displaces what is behind it by a few millimetres, a few pixels at 0.5 m.
    refraction_shift_px: float = 6.0
    # Without a background render: wrong pixels read this much farther along their ray (m).
    refraction_offset_m: tuple[float, float] = (0.01, 0.10)
    # Range from which ``corrupt_depth`` draws the severity when it is not given.
    severity_range: tuple[float, float] = (0.3, 1.0)

    def __post_init__(self) -> None:
        for name in ("corrupt_fraction", "hole_share"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(name, f"{getattr(self, name)}, expected in [0, 1]")
        if self.blob_sigma_px <= 0:
            raise ConfigError("blob_sigma_px", f"{self.blob_sigma_px}, expected > 0")
        if self.edge_width_px < 0 or self.refraction_shift_px < 0:
            raise ConfigError("edge_width_px", "edge width and refraction shift must be >= 0")
        low, high = self.refraction_offset_m
        if not 0 <= low <= high:
            raise ConfigError("refraction_offset_m", f"{self.refraction_offset_m}, expected 0 <= low <= high")
        low, high = self.severity_range
        if not 0 <= low <= high <= 1:
            raise ConfigError("severity_range", f"{self.severity_range}, expected 0 <= low <= high <= 1")


def axial_noise_std_m(
    depth_m: npt.ArrayLike, focal_px: float, config: D435NoiseConfig
) -> npt.NDArray[np.float64]:
    """D435 RMS depth error (m) at z-depth ``depth_m`` (m) for a depth camera of focal length ``focal_px``.

    With fx = 444 px (848 px over 87 degrees) this is 0.9 mm at 0.5 m and 3.6 mm at 1 m.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    return z * z * config.subpixel / (focal_px * config.baseline_m)


def _blob_field(shape: tuple[int, int], sigma_px: float, rng: np.random.Generator) -> npt.NDArray[np.float32]:
    """Smooth random field (H, W): white noise blurred by a Gaussian, so thresholds give blobs.

    Drawn on a grid ``step`` times coarser and upsampled bilinearly: the same smoothness for a
    fraction of the cost, since the field has no detail below sigma anyway.
    """
    step = max(1, int(sigma_px // 2))
    coarse_shape = (shape[0] // step + 2, shape[1] // step + 2)
    coarse = ndimage.gaussian_filter(
        rng.standard_normal(coarse_shape, dtype=np.float32), sigma_px / step, mode="reflect", truncate=3.0
    )
    return ndimage.zoom(coarse, step, order=1, mode="nearest")[: shape[0], : shape[1]]


def _top_fraction(
    field: npt.NDArray[np.float32], mask: npt.NDArray[np.bool_], fraction: float
) -> npt.NDArray[np.bool_]:
    """The ``fraction`` of ``mask`` pixels where ``field`` is highest (blobs of the field)."""
    if fraction <= 0 or not mask.any():
        return np.zeros_like(mask)
    if fraction >= 1:
        return mask.copy()
    threshold = np.quantile(field[mask], 1.0 - fraction)
    return mask & (field > threshold)


def corrupt_depth(
    depth_m: npt.NDArray[np.floating],
    transparent_mask: npt.NDArray[np.bool_],
    focal_px: float,
    rng: np.random.Generator,
    noise: D435NoiseConfig = D435NoiseConfig(),
    corruption: TransparentCorruptionConfig = TransparentCorruptionConfig(),
    severity: float | None = None,
    background_depth_m: npt.NDArray[np.floating] | None = None,
) -> npt.NDArray[np.float32]:
    """What a D435 would report for a rendered depth image with transparent objects in it.

    Args:
        depth_m: (H, W) ideal z-depth in metres (the render with the glass), 0 = no return.
        transparent_mask: (H, W) bool, True on glass pixels (``render.segmentation == glass_body``).
        focal_px: focal length of the depth camera in pixels (fx).
        severity: in [0, 1]. 0: the glass reads like an opaque surface (sensor noise only).
            1: every glass pixel is a hole or shows the background through the glass, and a
            silhouette band of ``edge_width_px`` is lost. None: drawn from ``severity_range``.
        background_depth_m: (H, W) depth of the same view without the glass (``render_camera`` with
            ``hidden_bodies``); wrong pixels read it, shifted by refraction. None: wrong pixels read
            ``refraction_offset_m`` farther along their ray instead.

    Returns:
        (H, W) float32 z-depth in metres, 0 where the sensor reports nothing; quantisation to the
        1 mm depth unit happens when the frame is written as uint16.
    """
    if depth_m.shape != transparent_mask.shape:
        raise ConfigError("transparent_mask", f"shape {transparent_mask.shape}, expected {depth_m.shape}")
    if background_depth_m is not None and background_depth_m.shape != depth_m.shape:
        raise ConfigError("background_depth_m", f"shape {background_depth_m.shape}, expected {depth_m.shape}")
    if severity is None:
        severity = float(rng.uniform(*corruption.severity_range))
    if not 0 <= severity <= 1:
        raise ConfigError("severity", f"{severity}, expected in [0, 1]")
    height, width = depth_m.shape
    scale = width / 640.0
    out = np.asarray(depth_m, dtype=np.float32).copy()
    mask = transparent_mask & (out > 0)

    if mask.any() and severity > 0:
        # Work in the glass's bounding box (plus the blur support): the rest of the frame is untouched.
        rows, cols = np.nonzero(mask)
        pad = int(np.ceil(3 * corruption.blob_sigma_px * scale + corruption.refraction_shift_px * scale)) + 1
        r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, height)
        c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, width)
        box = (slice(r0, r1), slice(c0, c1))
        glass = mask[box]
        sigma = corruption.blob_sigma_px * scale

        corrupted = _top_fraction(
            _blob_field(glass.shape, sigma, rng), glass, severity * corruption.corrupt_fraction
        )
        holes = _top_fraction(_blob_field(glass.shape, sigma, rng), corrupted, corruption.hole_share)
        wrong = corrupted & ~holes
        edge_px = int(round(severity * corruption.edge_width_px * scale))
        if edge_px > 0:
            holes |= glass & ~ndimage.binary_erosion(glass, iterations=edge_px, border_value=0)

        patch = out[box]
        if background_depth_m is not None:
            # Refraction displaces the background by a smooth random offset field.
            shift = severity * corruption.refraction_shift_px * scale
            field_v = _blob_field(glass.shape, 4 * sigma, rng)
            field_u = _blob_field(glass.shape, 4 * sigma, rng)
            norm = max(float(np.abs(field_v).max()), float(np.abs(field_u).max()), 1e-12)
            grid_v, grid_u = np.nonzero(wrong)
            src_v = np.clip(np.rint(grid_v + r0 + shift * field_v[wrong] / norm), 0, height - 1).astype(
                np.intp
            )
            src_u = np.clip(np.rint(grid_u + c0 + shift * field_u[wrong] / norm), 0, width - 1).astype(
                np.intp
            )
            patch[wrong] = np.asarray(background_depth_m, dtype=np.float32)[src_v, src_u]
        else:
            low, high = corruption.refraction_offset_m
            field = _blob_field(glass.shape, 4 * sigma, rng)
            # Smooth offsets across the glass, spread over [low, high] by the field's z-score.
            offset = low + (high - low) * (0.5 + 0.5 * np.tanh(field / max(float(field.std()), 1e-12)))
            # Changing z at a fixed pixel moves the point along that pixel's ray.
            patch[wrong] += offset[wrong].astype(np.float32)
        patch[holes] = 0.0

    # Axial noise on every pixel with a return, sigma(z) = k z^2 (a hole stays 0 since 0^2 = 0).
    k = np.float32(noise.subpixel / (focal_px * noise.baseline_m))
    out += k * out * out * rng.standard_normal(out.shape, dtype=np.float32)
    out[(out < noise.min_range_m) | (out > noise.max_range_m)] = 0.0
    return out


def tint_glass(
    rgb: npt.NDArray[np.uint8],
    transparent_mask: npt.NDArray[np.bool_],
    tint: tuple[int, int, int] = (200, 225, 255),
    alpha: float = 0.2,
) -> npt.NDArray[np.uint8]:
    """Colour of a transparent object: the background seen through it, blended towards ``tint``.

    Args:
        rgb: (H, W, 3) uint8 render without the glass (``hidden_bodies``), i.e. what shows through.
        transparent_mask: (H, W) bool glass pixels, from the render with the glass.
        tint: RGB of the glass (0-255); alpha: weight of the tint in [0, 1].

    Returns a new (H, W, 3) uint8 image; pixels off the mask are unchanged.
    """
    if not 0 <= alpha <= 1:
        raise ConfigError("alpha", f"{alpha}, expected in [0, 1]")
    out = rgb.copy()
    blended = (1 - alpha) * rgb[transparent_mask].astype(np.float32) + alpha * np.asarray(
        tint, dtype=np.float32
    )
    out[transparent_mask] = np.clip(np.rint(blended), 0, 255).astype(np.uint8)
    return out
