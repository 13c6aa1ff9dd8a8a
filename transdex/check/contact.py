"""Tactile against vision: where the pads say they touch, do the cameras see anything?

Each taxel registering a force (the conversion's threshold) is placed by FK on its pad's link, then:

- its distance to the nearest object point the cameras see (hand-object crop points that are neither the
  FK hand nor the table), reported per pad; transparent glass reads little depth, so on glassware this
  distance is large even for a true contact and is reported, not judged;
- whether some camera sees a surface there: at the taxel's pixel (and its neighbours) a depth within
  ``surface_tolerance_mm`` of the taxel's, or no reading at all (a hole, what glass gives). A true contact
  lies on the finger and the object, so a camera that sees the spot sees one of them; a pad mapped to the
  wrong link puts its contacts where the cameras see through, or inside the robot. A pad with too small a
  share of its contacts on a seen surface is flagged.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from transdex.check.frames import SessionFrames
from transdex.check.report import Finding
from transdex.geometry.transforms import invert_pose, transform_points

WINDOW_PER_640_PX = 4  # pixels around the taxel's, for a 640-pixel-wide image (scales with the width)


def check_contact(frames: SessionFrames) -> tuple[list[Finding], dict[str, list[float]]]:
    """Per pad: the share of its contacting taxels on a surface the cameras see, and their median
    distance (mm) to the nearest object point."""
    config = frames.config
    pads = frames.rig.tactile.pads
    starts = np.cumsum([0] + [p.taxel_count for p in pads])
    seen: list[list[bool]] = [[] for _ in pads]
    distances: list[list[float]] = [[] for _ in pads]
    times: list[list[float]] = [[] for _ in pads]
    for s in range(len(frames.frames)):
        pressed = np.flatnonzero(frames.forces[s, :, 2] > config.convert.tactile_threshold_n)
        if not pressed.size:
            continue
        positions = frames.taxel_positions[s, pressed]
        on_surface = _on_seen_surface(frames, s, positions)
        objects = frames.object_points(s)
        found = cKDTree(objects).query(positions)[0] * 1000 if len(objects) else np.full(len(pressed), np.nan)
        pad_of = np.searchsorted(starts, pressed, side="right") - 1
        for pad, surface, distance in zip(pad_of, on_surface, found, strict=True):
            seen[pad].append(bool(surface))
            distances[pad].append(float(distance))
            times[pad].append(float(frames.t_s[s]))
    findings, worst = [], {}
    for pad, on, values, at in zip(pads, seen, distances, times, strict=True):
        subject = f"pad {pad.name}"
        if len(on) < config.min_pad_contacts:
            note = f"{len(on)} contacting taxel-frames: too few to judge"
            findings.append(
                Finding(
                    "tactile",
                    subject,
                    "contacts_on_seen_surface",
                    None,
                    config.min_seen_contacts,
                    False,
                    {},
                    note,
                )
            )
            continue
        share = float(np.mean(on))
        finite = np.array(values)[np.isfinite(values)]
        estimate = {
            "contacts": len(on),
            "link": pad.link,
            "to_object_median_mm": float(np.median(finite)) if finite.size else None,
            "to_object_p95_mm": float(np.percentile(finite, 95)) if finite.size else None,
        }
        flagged = share < config.min_seen_contacts
        findings.append(
            Finding(
                "tactile",
                subject,
                "contacts_on_seen_surface",
                share,
                config.min_seen_contacts,
                flagged,
                estimate,
            )
        )
        if flagged:
            unseen = sorted({t for t, o in zip(at, on, strict=True) if not o})
            worst[subject] = unseen[:3]
    return findings, worst


def _on_seen_surface(frames: SessionFrames, sample: int, positions: npt.NDArray) -> npt.NDArray[np.bool_]:
    """(K,) whether some camera sees a surface, or reads nothing, at each base-frame position (K, 3)."""
    tolerance = frames.config.surface_tolerance_mm / 1000
    result = np.zeros(len(positions), dtype=bool)
    for camera in frames.cameras.values():
        k = camera.spec.intrinsics
        radius = max(1, round(WINDOW_PER_640_PX * k.width / 640))
        depth = camera.depth[sample] * camera.spec.depth_scale_m
        local = transform_points(invert_pose(camera.base_from_camera[sample]), positions)
        z = local[:, 2]
        ahead = z > frames.config.convert.min_depth_m
        u = np.rint(k.fx * local[:, 0] / np.where(ahead, z, 1.0) + k.cx).astype(np.int64)
        v = np.rint(k.fy * local[:, 1] / np.where(ahead, z, 1.0) + k.cy).astype(np.int64)
        inside = ahead & (u >= radius) & (u < k.width - radius) & (v >= radius) & (v < k.height - radius)
        for i in np.flatnonzero(inside & ~result):
            window = depth[v[i] - radius : v[i] + radius + 1, u[i] - radius : u[i] + radius + 1]
            result[i] = bool(((window == 0) | (np.abs(window - z[i]) < tolerance)).any())
    return result
