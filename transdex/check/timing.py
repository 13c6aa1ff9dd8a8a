"""Time offsets between devices, estimated from the data: the lag at which a device's motion best matches
the robot's, searched over a window of lags.

A device ``late`` by L stamps at t + L what happened at t; then its manifest ``clock_offset_s`` should be
lower by L. Signals are compared as velocities (offsets and gains of a calibration drop out) by normalised
cross-correlation, refined to below the search step by a parabola through the peak:

- mocap: the wrist rigid body moved into the base frame (rig calibration) against the commanded EE position;
- glove: its angles through the rig's glove mapping against the commanded hand joints;
- cameras: the distance of each camera's hand points to the FK hand at lagged joint positions (the minimum,
  not a correlation, so its peak score is the distance it falls to).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from formats.manus_csv import read_manus_csv
from formats.motive_csv import read_motive_csv
from formats.robot_csv import RobotLog
from formats.robot_stream import read_robot_stream
from transdex.check.config import CheckConfig
from transdex.check.extrinsics import hand_points_of
from transdex.check.frames import SessionFrames
from transdex.check.report import Finding
from transdex.geometry.transforms import pose_matrix
from transdex.pipeline.observations import ObservationBuilder

STEP_S = 0.005  # search step of the correlations (the robot log's 100 Hz is 10 ms)
VELOCITY_HALF_S = 0.025  # half the baseline of the velocities compared
CAMERA_STEP_S = 0.02  # search step of the camera distances (each step is a pass of FK and KD-tree queries)
CAMERA_POINTS = 300  # of each frame's hand points the camera offset search reads


def lag_by_correlation(
    t_ref: npt.NDArray[np.float64],
    ref: npt.NDArray[np.float64],
    t_dev: npt.NDArray[np.float64],
    dev: npt.NDArray[np.float64],
    max_lag_s: float,
) -> tuple[float, float]:
    """``(lag_s, peak)``: how late ``dev`` (M, D) at times ``t_dev`` runs behind ``ref`` (N, D), and the
    normalised correlation of their velocities there. Non-finite rows are missing samples."""
    start, end = max(t_ref[0], t_dev[0]) + max_lag_s, min(t_ref[-1], t_dev[-1]) - max_lag_s
    if end - start < 10 * max_lag_s / 5:  # too short a shared stretch to tell the lags apart
        return float("nan"), float("nan")
    grid = np.arange(start, end, STEP_S)
    a = _velocity(t_ref, ref, grid)
    lags = np.arange(-max_lag_s, max_lag_s + STEP_S / 2, STEP_S)
    scores = np.array([_correlation(a, _velocity(t_dev, dev, grid + lag)) for lag in lags])
    if not np.isfinite(scores).any():
        return float("nan"), float("nan")
    best = int(np.nanargmax(scores))
    return float(lags[best] + _parabola(scores, best) * STEP_S), float(scores[best])


def _velocity(t: npt.NDArray, values: npt.NDArray, grid: npt.NDArray) -> npt.NDArray[np.float64]:
    """Central differences over +-VELOCITY_HALF_S: long enough to average a device's sample noise out."""
    return _resample(t, values, grid + VELOCITY_HALF_S) - _resample(t, values, grid - VELOCITY_HALF_S)


def _resample(t: npt.NDArray, values: npt.NDArray, grid: npt.NDArray) -> npt.NDArray[np.float64]:
    finite = np.all(np.isfinite(values), axis=1)
    out = np.stack([np.interp(grid, t[finite], values[finite, d]) for d in range(values.shape[1])], axis=1)
    # A sample missing for longer than a few steps (occlusion) leaves the grid there unmatched.
    gap = np.interp(grid, t[finite], np.r_[0.0, np.diff(t[finite])]) if finite.sum() > 1 else grid
    out[np.abs(gap) > 0.05] = np.nan
    return out


def _correlation(a: npt.NDArray, b: npt.NDArray) -> float:
    both = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    if both.sum() < 3:
        return float("nan")
    a, b = a[both] - a[both].mean(axis=0), b[both] - b[both].mean(axis=0)
    norm = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / norm) if norm > 0 else float("nan")


def _parabola(scores: npt.NDArray, best: int) -> float:
    """Offset (in steps, within +-0.5) of the vertex of the parabola through the peak and its neighbours."""
    if best == 0 or best == len(scores) - 1 or not np.all(np.isfinite(scores[best - 1 : best + 2])):
        return 0.0
    left, centre, right = scores[best - 1 : best + 2]
    curvature = left - 2 * centre + right
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5)) if curvature < 0 else 0.0


def check_timing(frames: SessionFrames) -> list[Finding]:
    """The estimated offset of mocap, glove and each camera against the robot."""
    session, rig, config = frames.session, frames.rig, frames.config
    max_lag = config.max_lag_ms / 1000
    robot = read_robot_stream(session.streams["robot"], rig)
    robot_t = robot.t_s + session.streams["robot"].clock_offset_s
    signals = {}
    if "mocap" in session.streams:
        take = read_motive_csv(session.streams["mocap"].path)
        body = take.rigid_bodies[rig.mocap.rigid_body]
        poses = rig.mocap.base_from_mocap.matrix() @ pose_matrix(body.position_m, body.quat_xyzw)
        ee = (poses @ rig.mocap.rigid_body_from_ee.matrix())[:, :3, 3]
        mocap_t = take.t_s + session.streams["mocap"].clock_offset_s
        signals["mocap"] = ("vs commanded EE position", robot.target_ee[:, :3], mocap_t, ee)
    if "glove" in session.streams:
        glove = read_manus_csv(session.streams["glove"].path)
        order = [glove.channels.index(c) for c in rig.glove.channels]
        joints = rig.glove.joint_positions(glove.values_deg[:, order])
        columns = [robot.hand_joint_names.index(j) for j in rig.glove.joints]
        glove_t = glove.t_s + session.streams["glove"].clock_offset_s
        signals["glove"] = ("vs commanded hand joints", robot.hand_targets[:, columns], glove_t, joints)
    findings = []
    for name, (against, reference, t_dev, values) in signals.items():
        lag, peak = lag_by_correlation(robot_t, reference, t_dev, values, max_lag)
        findings.append(lag_finding(name, against, lag, peak, peak, config))
    for name in frames.cameras:
        lag, score, at_zero = _camera_lag(frames, name, robot, robot_t)
        trusted = 1.0 if at_zero - score > 0.5 else 0.0  # the lag must buy at least half a millimetre
        finding = lag_finding(f"camera/{name}", "vs FK hand", lag, trusted, score, config)
        finding.estimate.update({"median_mm_at_lag": score, "median_mm_at_zero": at_zero})
        findings.append(finding)
    return findings


def lag_finding(
    subject: str, against: str, lag_s: float, trust: float, peak: float, config: CheckConfig
) -> Finding:
    """The finding of an offset estimate: judged only where ``trust`` reaches ``min_correlation``."""
    if not np.isfinite(lag_s):
        return Finding(
            "timing", subject, "offset_ms", None, config.lag_ms, False, {}, f"{against}: no motion to compare"
        )
    lag_ms = lag_s * 1000
    trusted = bool(np.isfinite(trust) and trust >= config.min_correlation)
    flagged = trusted and abs(lag_ms) > config.lag_ms
    estimate = {"peak": peak, "clock_offset_s_change": -lag_s}
    note = against if trusted else f"{against}: weak peak, not judged"
    return Finding("timing", subject, "offset_ms", lag_ms, config.lag_ms, flagged, estimate, note)


def _camera_lag(
    frames: SessionFrames, camera: str, robot: RobotLog, robot_t: npt.NDArray
) -> tuple[float, float, float]:
    """``(lag_s, median_mm there, median_mm at lag 0)`` of ``camera``'s hand points against FK at lagged joints."""
    # A few hundred points a frame place the hand as well as all of them, for a fraction of the queries.
    rng = np.random.default_rng(frames.config.seed)
    points = [
        _at_most(hand_points_of(frames, camera, s), CAMERA_POINTS, rng) for s in range(len(frames.frames))
    ]
    if sum(len(p) for p in points) < 50:
        return float("nan"), float("nan"), float("nan")
    max_lag = frames.config.max_lag_ms / 1000
    lags = np.arange(-max_lag, max_lag + CAMERA_STEP_S / 2, CAMERA_STEP_S)
    builder = ObservationBuilder(frames.rig, frames.robot, frames.config.convert)
    medians = []
    for lag in lags:
        # The camera late by ``lag`` shows at t what the joints held at t - lag.
        t = frames.t_s - lag
        q = np.stack(
            [
                np.interp(t, robot_t, robot.joint_positions[:, j])
                for j in range(robot.joint_positions.shape[1])
            ],
            axis=1,
        )
        link_poses = frames.robot.link_poses(q)
        distances = []
        for s, cloud in enumerate(points):
            if len(cloud):
                # The camera moves with its parent link: place its points by the lagged pose too.
                camera_pose = frames.cameras[camera].base_from_camera[s]
                lagged = builder.camera_poses(link_poses[s])[camera]
                moved = (lagged @ np.linalg.inv(camera_pose))[:3]
                cloud = cloud @ moved[:, :3].T + moved[:, 3]
                hand = frames.hand.posed(link_poses[s])
                distances.append(cKDTree(hand).query(cloud)[0])
        medians.append(float(np.median(np.concatenate(distances))) * 1000)
    medians = np.array(medians)
    best = int(np.argmin(medians))
    lag = lags[best] + _parabola(-medians, best) * CAMERA_STEP_S
    return float(lag), float(medians[best]), float(medians[np.argmin(np.abs(lags))])


def _at_most(points: npt.NDArray, count: int, rng: np.random.Generator) -> npt.NDArray:
    """``points`` (N, 3), or ``count`` of them drawn without replacement."""
    return points if len(points) <= count else points[rng.choice(len(points), count, replace=False)]
