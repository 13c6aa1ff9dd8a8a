"""Camera extrinsics: how far each camera's view of the hand lies from the hand posed by FK, and the
rigid correction of the camera's calibration that would lay one on the other.

The correction is found in the camera's parent frame (a link for a wrist camera, the base for a table
camera), over the sampled frames together, so that it is the fix to write into the rig profile:
``parent_from_camera`` becomes ``correction @ parent_from_camera``. It is a registration of its own
(``geometry/registration`` aligns two clouds; this aligns one camera's view of many frames, each frame's
points against that frame's FK hand, so the view cannot slide along fingers that a union of frames
would smear): a coarse grid of shifts scored by how many points land on the hand, then point-to-point
ICP with a pairing distance that shrinks pass by pass, so that the object's points next to the fingers
drop out.

The distances reported are those of the hand's points, which are the points the corrected calibration
lays on the FK hand (within ``hand_inlier_mm``), measured with the recorded calibration: clutter (the
object, the table) stays out of them on a good camera and a bad one alike.
"""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt

from transdex.check.frames import SessionFrames
from transdex.check.report import Finding
from transdex.geometry.transforms import invert_pose, quat_from_matrix, rotvec_from_matrix, transform_points

GRID_STEPS = np.arange(-3, 4) / 3  # shifts of the coarse search, in units of hand_match_mm per axis
GRID_POINTS = 3000  # points scored per shift, drawn from all frames
ICP_PASSES = (0.5, 0.3, 0.2, 0.12)  # pairing distances, in units of hand_match_mm
ICP_ITERATIONS = 6  # per pass
ICP_POINTS = 12000  # points the fit reads, drawn from all frames
MIN_HAND_POINTS = 50


def hand_points_of(frames: SessionFrames, camera: str, sample: int) -> npt.NDArray[np.float32]:
    """The points of ``camera`` at ``sample`` within ``hand_match_mm`` of the FK hand (hand and clutter)."""
    points = frames.hand_box_points(camera, sample)
    return points[frames.hand_distances(points, sample) < frames.config.hand_match_mm / 1000]


def check_extrinsics(frames: SessionFrames) -> tuple[list[Finding], dict[str, list[float]]]:
    """Per camera: median and 95th percentile distance (mm) of its hand points to the FK hand, and the
    correction (translation mm, rotation deg) that minimises it. Returns the findings and each camera's
    worst frames (session s)."""
    config = frames.config
    findings, worst = [], {}
    for name, camera in frames.cameras.items():
        subject = f"camera/{name}"
        views = [hand_points_of(frames, name, s) for s in range(len(frames.frames))]
        if sum(len(v) for v in views) < MIN_HAND_POINTS:
            note = f"{sum(len(v) for v in views)} points near the hand in its view: too few to measure"
            findings.append(
                Finding("extrinsics", subject, "median_mm", None, config.extrinsic_median_mm, False, {}, note)
            )
            continue
        base_from_parent = [
            pose @ invert_pose(camera.spec.parent_from_camera.matrix()) for pose in camera.base_from_camera
        ]
        sources = [
            transform_points(invert_pose(m), v.astype(np.float64))
            for m, v in zip(base_from_parent, views, strict=True)
        ]
        # The fit reads a random subset (the same for a seed): more points pin the pose no better.
        rng = np.random.default_rng(config.seed)
        total = sum(len(v) for v in sources)
        fit = [v[rng.random(len(v)) < ICP_POINTS / total] for v in sources]
        correction = _correction(frames, base_from_parent, fit)
        per_frame, corrected_distances = [], []
        for s, (view, source) in enumerate(zip(views, sources, strict=True)):
            after = frames.hand_trees[s].query(transform_points(base_from_parent[s] @ correction, source))[0]
            on_hand = after < config.hand_inlier_mm / 1000
            per_frame.append(frames.hand_distances(view[on_hand], s) * 1000)
            corrected_distances.append(after[on_hand] * 1000)
        distances = np.concatenate(per_frame)
        if distances.size < MIN_HAND_POINTS:
            note = "the correction lays too few points on the hand: no estimate"
            findings.append(
                Finding("extrinsics", subject, "median_mm", None, config.extrinsic_median_mm, False, {}, note)
            )
            continue
        medians = np.array([np.median(d) if d.size else 0.0 for d in per_frame])
        worst[subject] = [float(t) for t in frames.t_s[np.argsort(-medians)[:3]]]
        median = float(np.median(distances))
        corrected_median = float(np.median(np.concatenate(corrected_distances)))
        corrected = correction @ camera.spec.parent_from_camera.matrix()
        estimate = {
            "p95_mm": float(np.percentile(distances, 95)),
            "corrected_median_mm": corrected_median,
            "hand_points": int(distances.size),
            "correction_mm": float(np.linalg.norm(correction[:3, 3]) * 1000),
            "correction_deg": float(np.degrees(np.linalg.norm(rotvec_from_matrix(correction[:3, :3])))),
            "correction_xyz_mm": (correction[:3, 3] * 1000).round(2).tolist(),
            "corrected_parent_from_camera": {
                "xyz": corrected[:3, 3].round(5).tolist(),
                "quat_xyzw": quat_from_matrix(corrected[:3, :3]).round(6).tolist(),
            },
        }
        # Flagged when the hand lies far, or when the correction brings it much closer: a view that
        # slides along the fingers keeps small distances while the calibration is off. A correction that
        # gains little is not judged: it is where the view does not pin the pose (a far camera).
        flagged = median > config.extrinsic_median_mm or median - corrected_median > config.extrinsic_gain_mm
        findings.append(
            Finding("extrinsics", subject, "median_mm", median, config.extrinsic_median_mm, flagged, estimate)
        )
    return findings, worst


def _correction(
    frames: SessionFrames, base_from_parent: list[npt.NDArray], sources: list[npt.NDArray]
) -> npt.NDArray[np.float64]:
    """(4, 4) ``parent_from_parent'`` laying the parent-frame ``sources`` (one per sampled frame) on the FK hand."""
    match_m = frames.config.hand_match_mm / 1000
    inlier_m = frames.config.hand_inlier_mm / 1000
    rng = np.random.default_rng(frames.config.seed)
    total = sum(len(s) for s in sources)
    drawn = [s[rng.random(len(s)) < GRID_POINTS / total] for s in sources]
    shifts = np.array(list(itertools.product(GRID_STEPS * match_m, repeat=3)))
    scores = np.zeros(len(shifts))
    for s, points in enumerate(drawn):
        if len(points):
            moved = (points[None] + shifts[:, None]).reshape(-1, 3)
            distance = frames.hand_trees[s].query(transform_points(base_from_parent[s], moved))[0]
            scores += (distance.reshape(len(shifts), -1) < inlier_m).sum(axis=1)
    correction = np.eye(4)
    correction[:3, 3] = shifts[int(np.argmax(scores))]
    for fraction in ICP_PASSES:
        for _ in range(ICP_ITERATIONS):
            found, wanted = [], []
            for s, source in enumerate(sources):
                if not len(source):
                    continue
                distance, index = frames.hand_trees[s].query(
                    transform_points(base_from_parent[s] @ correction, source)
                )
                keep = distance < fraction * match_m
                found.append(source[keep])
                wanted.append(
                    transform_points(invert_pose(base_from_parent[s]), frames.hand_points[s][index[keep]])
                )
            if sum(len(f) for f in found) < MIN_HAND_POINTS:
                return correction
            correction = rigid_fit(np.concatenate(found), np.concatenate(wanted))
    return correction


def rigid_fit(source: npt.NDArray[np.float64], target: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(4, 4) least-squares rigid motion taking (N, 3) ``source`` onto paired (N, 3) ``target`` (Kabsch)."""
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - source_mean).T @ (target - target_mean))
    sign = np.sign(np.linalg.det(vt.T @ u.T))  # a reflection is no rigid motion
    rotation = vt.T @ np.diag([1.0, 1.0, sign]) @ u.T
    result = np.eye(4)
    result[:3, :3] = rotation
    result[:3, 3] = target_mean - rotation @ source_mean
    return result
