"""What the policy will see: whether the object survives the depth camera and the crops.

- valid depth over the object region: the fraction of each camera's pixels with a depth reading, over the
  image of the hand-object crop box less the FK hand's (what the object fills, with what is behind it);
  glass reading nothing drives it down;
- the fraction of object points the workspace crop keeps (an object lifted out of it is lost);
- hand-object crop points per frame before FPS (too few and FPS repeats points);
- frames where no taxel registers a force (over every valid frame of the clock).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from formats.camera import CameraIntrinsics
from transdex.check.config import CheckConfig
from transdex.check.frames import SessionFrames
from transdex.check.report import Finding
from transdex.geometry.pointcloud import crop_box
from transdex.geometry.transforms import invert_pose, transform_points

HAND_RADIUS_PER_640_PX = 6  # pixels each point of the FK hand sample covers, for a 640-wide image


def check_observation(frames: SessionFrames) -> tuple[list[Finding], dict[str, list[float]]]:
    config, convert = frames.config, frames.config.convert
    findings, worst = [], {}
    for name in frames.cameras:
        fractions = np.array([_object_valid_fraction(frames, name, s) for s in range(len(frames.frames))])
        subject = f"camera/{name}"
        if not np.isfinite(fractions).any():
            findings.append(
                Finding(
                    "observation",
                    subject,
                    "object_valid_depth",
                    None,
                    config.min_object_valid_depth,
                    False,
                    {},
                    "no contact in view: no object region",
                )
            )
            continue
        value = float(np.nanmedian(fractions))
        flagged = value < config.min_object_valid_depth
        findings.append(
            Finding(
                "observation",
                subject,
                "object_valid_depth",
                value,
                config.min_object_valid_depth,
                flagged,
                {"min": float(np.nanmin(fractions))},
            )
        )
        if flagged:
            worst[subject] = [float(t) for t in frames.t_s[np.argsort(np.nan_to_num(fractions, nan=2.0))[:3]]]
    objects = [frames.object_points(s) for s in range(len(frames.frames))]
    total = sum(len(o) for o in objects)
    kept = sum(int(crop_box(o, convert.workspace_lo, convert.workspace_hi).sum()) for o in objects)
    value = kept / total if total else None
    findings.append(
        Finding(
            "observation",
            "workspace crop",
            "object_points_kept",
            value,
            config.min_crop_kept,
            value is not None and value < config.min_crop_kept,
            {"object_points": total},
        )
    )
    counts = []
    for s in range(len(frames.frames)):
        clouds = [frames.hand_box_points(name, s) for name in frames.cameras]
        cloud = np.concatenate(clouds) if clouds else np.zeros((0, 3), np.float32)
        counts.append(int(crop_box(cloud, convert.workspace_lo, convert.workspace_hi).sum()))
    findings.append(hand_object_finding(counts, config))
    valid = frames.aligned.valid
    findings.append(
        no_contact_finding(
            (frames.aligned.tactile_forces[valid, :, 2] > convert.tactile_threshold_n).any(axis=1), config
        )
    )
    return findings, worst


def hand_object_finding(counts: list[int], config: CheckConfig) -> Finding:
    """The hand-object crop's points per frame (before FPS), judged by their median."""
    median = float(np.median(counts))
    flagged = median < config.min_hand_object_points
    estimate = {"min": int(min(counts)), "fps_points": config.convert.hand_object_points}
    return Finding(
        "observation",
        "hand-object cloud",
        "points_per_frame",
        median,
        config.min_hand_object_points,
        flagged,
        estimate,
    )


def no_contact_finding(touching: np.ndarray, config: CheckConfig) -> Finding:
    """The fraction of frames (``touching`` (T,): any taxel registers a force) without a contact."""
    no_contact = float(1.0 - touching.mean()) if touching.size else 1.0
    flagged = no_contact > config.max_no_contact_fraction
    return Finding(
        "observation",
        "tactile",
        "no_contact_fraction",
        no_contact,
        config.max_no_contact_fraction,
        flagged,
        {"frames": int(touching.size)},
    )


def _object_valid_fraction(frames: SessionFrames, camera: str, sample: int) -> float:
    """Fraction with a depth reading of ``camera``'s object-region pixels at ``sample`` (NaN: no region).

    The object region is where the pads say the object is: the pixels within ``object_radius_mm`` of a
    contacting taxel, less those the FK hand covers (near the wrist camera the fingers read nothing,
    too close for stereo)."""
    config, convert = frames.config, frames.config.convert
    view = frames.cameras[camera]
    k = view.spec.intrinsics
    camera_from_base = invert_pose(view.base_from_camera[sample])
    pressed = frames.forces[sample, :, 2] > convert.tactile_threshold_n
    contacts = transform_points(camera_from_base, frames.taxel_positions[sample, pressed])
    contacts = contacts[contacts[:, 2] > convert.min_depth_m]
    if not len(contacts):
        return float("nan")
    region = _discs(k, contacts, k.fx * config.object_radius_mm / 1000 / contacts[:, 2])
    hand = transform_points(camera_from_base, frames.hand_points[sample])
    hand = hand[hand[:, 2] > 0.01]
    # The hand's surface sample is sparse in the image of a near finger: each point covers a few pixels.
    region &= ~_covered(k, hand, max(1, round(HAND_RADIUS_PER_640_PX * k.width / 640)))
    return float((view.depth[sample][region] > 0).mean()) if region.any() else float("nan")


def _pixels(k: CameraIntrinsics, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest pixel (column, row) of camera-frame points (N, 3) in front of the camera."""
    u = np.rint(k.fx * points[:, 0] / points[:, 2] + k.cx).astype(np.int64)
    return u, np.rint(k.fy * points[:, 1] / points[:, 2] + k.cy).astype(np.int64)


def _covered(k: CameraIntrinsics, points: np.ndarray, radius_px: int) -> np.ndarray:
    """(H, W) mask of the pixels within ``radius_px`` of a camera-frame point's (N, 3)."""
    mask = np.zeros((k.height, k.width), dtype=bool)
    u, v = _pixels(k, points)
    inside = (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
    mask[v[inside], u[inside]] = True
    return ndimage.binary_dilation(mask, structure=_disc(radius_px))


def _discs(k: CameraIntrinsics, points: np.ndarray, radii_px: np.ndarray) -> np.ndarray:
    """(H, W) mask of the discs of ``radii_px`` (N,) around camera-frame points (N, 3), each stamped on its
    own window (a few hundred contacts of varied radii)."""
    mask = np.zeros((k.height, k.width), dtype=bool)
    for uc, vc, radius in zip(*_pixels(k, points), np.ceil(radii_px).astype(np.int64), strict=True):
        disc = _disc(int(radius))
        u0, v0 = int(uc) - int(radius), int(vc) - int(radius)
        a0, b0 = max(v0, 0), max(u0, 0)
        a1, b1 = min(v0 + disc.shape[0], k.height), min(u0 + disc.shape[1], k.width)
        if a1 > a0 and b1 > b0:
            mask[a0:a1, b0:b1] |= disc[a0 - v0 : a1 - v0, b0 - u0 : b1 - u0]
    return mask


def _disc(radius: int) -> np.ndarray:
    """(2r+1, 2r+1) bool disc."""
    offsets = np.arange(-radius, radius + 1)
    return offsets[:, None] ** 2 + offsets[None, :] ** 2 <= radius**2
