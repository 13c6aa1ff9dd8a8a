"""A session's streams read by their own readers and aligned onto the dataset clock.

Rules per stream type (docs/pipeline.md): joint states and commands are interpolated linearly,
mocap poses with slerp, images, tactile frames and glove samples take the nearest sample. A frame
whose sample is missing (beyond ``max_gap_periods`` of the stream's period, or an occluded mocap
row) is invalid for that stream and reported as a gap; nothing is filled in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from formats.errors import FormatError
from formats.manus_csv import read_manus_csv
from formats.motive_csv import read_motive_csv
from formats.realsense_bag import RealSenseBag
from formats.rig import Rig
from formats.robot_stream import read_robot_stream
from formats.session import Session
from formats.tactile_stream import read_tactile_stream
from transdex.pipeline.alignment import (
    Gap,
    align_nearest,
    dataset_clock,
    interpolate_linear,
    interpolate_pose,
)
from transdex.pipeline.config import ConvertConfig

logger = logging.getLogger(__name__)

REQUIRED = ("robot", "tactile")  # plus every camera; glove and mocap are optional


@dataclass(frozen=True)
class CameraTrack:
    """Which depth and color message each dataset frame uses, for one camera."""

    name: str
    depth_indices: npt.NDArray[np.int64]  # (T,)
    color_indices: npt.NDArray[np.int64]  # (T,)


@dataclass(frozen=True)
class AlignedSession:
    """Every stream of a session on the dataset clock ``t_s`` (T,), session seconds."""

    t_s: npt.NDArray[np.float64]
    valid: npt.NDArray[np.bool_]  # (T,) all required streams present
    joint_positions: npt.NDArray[np.float64]  # (T, 23) rad, measured
    target_ee: npt.NDArray[np.float64]  # (T, 6) EE pose (m, rotation vector) commanded at the next frame
    hand_targets: npt.NDArray[np.float64]  # (T, 16) rad, commanded at the next frame
    tactile_forces: npt.NDArray[np.float32]  # (T, 660, 3) N
    glove_deg: npt.NDArray[np.float64]  # (T, 20), zeros where glove_valid is False
    glove_valid: npt.NDArray[np.bool_]
    mocap: npt.NDArray[np.float64]  # (T, 7) wrist rigid body position (m) + quaternion xyzw, Motive world
    mocap_valid: npt.NDArray[np.bool_]
    cameras: tuple[CameraTrack, ...]
    gaps: tuple[Gap, ...]

    def segments(self, min_frames: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
        """Contiguous runs [start, stop) of valid frames: those of at least ``min_frames`` frames,
        and the shorter ones that are dropped."""
        edges = np.flatnonzero(np.diff(np.concatenate([[0], self.valid.astype(np.int8), [0]])))
        runs = list(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True))
        return [r for r in runs if r[1] - r[0] >= min_frames], [r for r in runs if r[1] - r[0] < min_frames]


def align_session(
    session: Session, rig: Rig, config: ConvertConfig, bags: dict[str, RealSenseBag]
) -> AlignedSession:
    """Read every stream of ``session`` and align it onto a clock at ``config.fps``; ``bags`` are the
    session's opened camera bags by camera name (opened once, read again for the images)."""
    entries = session.streams
    for name in REQUIRED:
        if name not in entries:
            raise FormatError(
                session.manifest_path, "streams", f"no {name!r} stream", f"the streams {REQUIRED} and cameras"
            )
    missing = [c.name for c in rig.cameras if f"camera/{c.name}" not in entries]
    if missing:
        raise FormatError(
            session.manifest_path, "streams", f"no stream for camera {missing[0]!r}", "one bag per rig camera"
        )

    robot = read_robot_stream(entries["robot"], rig)
    robot_t = robot.t_s + entries["robot"].clock_offset_s
    tactile = read_tactile_stream(entries["tactile"], rig)
    tactile_t = tactile.t_s + entries["tactile"].clock_offset_s

    camera_stamps = {}
    for camera in rig.cameras:
        entry = entries[f"camera/{camera.name}"]
        bag = bags[camera.name]
        found, expected = bag.intrinsics, camera.intrinsics
        if (found.width, found.height) != (expected.width, expected.height):
            raise FormatError(
                entry.path,
                "camera_info",
                f"{found.width}x{found.height} images",
                f"{expected.width}x{expected.height} as in the rig",
            )
        camera_stamps[camera.name] = (
            bag.depth_stamps_s + entry.clock_offset_s,
            bag.color_stamps_s + entry.clock_offset_s,
        )

    starts = [robot_t[0], tactile_t[0]] + [max(d[0], c[0]) for d, c in camera_stamps.values()]
    ends = [robot_t[-1], tactile_t[-1]] + [min(d[-1], c[-1]) for d, c in camera_stamps.values()]
    start, end = max(starts), min(ends)
    if end <= start:
        raise FormatError(
            session.manifest_path, "streams", "the streams do not overlap in time", "overlapping recordings"
        )
    clock = dataset_clock(start, end, config.fps)

    gaps: list[Gap] = []

    def max_gap(stream: str) -> float:
        return config.max_gap_periods / entries[stream].rate_hz

    q = interpolate_linear(robot_t, robot.joint_positions, clock, max_gap("robot"), stream="robot")
    # The action of frame k is the command the robot holds at the next frame, t_k + 1/fps: the target the
    # executor moves to over the frame (docs/formats/dataset.md, "Actions"). The last frame's is the log's last.
    action_t = np.minimum(clock + 1.0 / config.fps, robot_t[-1])
    ee = interpolate_linear(robot_t, robot.target_ee, action_t, max_gap("robot"), stream="robot")
    hand = interpolate_linear(robot_t, robot.hand_targets, action_t, max_gap("robot"), stream="robot")
    tac = align_nearest(tactile_t, clock, max_gap("tactile"), stream="tactile")
    valid = q.valid & ee.valid & hand.valid & tac.valid
    gaps += q.gaps + tac.gaps

    tracks = []
    for camera in rig.cameras:
        name = f"camera/{camera.name}"
        depth_t, color_t = camera_stamps[camera.name]
        depth = align_nearest(depth_t, clock, max_gap(name), stream=f"{name}/depth")
        color = align_nearest(color_t, clock, max_gap(name), stream=f"{name}/color")
        valid &= depth.valid & color.valid
        gaps += depth.gaps + color.gaps
        tracks.append(CameraTrack(camera.name, depth.indices, color.indices))

    glove_deg = np.zeros((clock.size, 20))
    glove_valid = np.zeros(clock.size, dtype=bool)
    if "glove" in entries:
        glove = read_manus_csv(entries["glove"].path)
        glove_t = glove.t_s + entries["glove"].clock_offset_s
        aligned = align_nearest(glove_t, clock, max_gap("glove"), stream="glove")
        channel_order = [glove.channels.index(c) for c in rig.glove.channels]
        glove_valid = aligned.valid
        glove_deg = np.where(glove_valid[:, None], glove.values_deg[aligned.indices][:, channel_order], 0.0)
        gaps += aligned.gaps

    mocap = np.zeros((clock.size, 7))
    mocap_valid = np.zeros(clock.size, dtype=bool)
    if "mocap" in entries:
        take = read_motive_csv(entries["mocap"].path)
        body = take.rigid_bodies.get(rig.mocap.rigid_body)
        if body is None:
            raise FormatError(
                entries["mocap"].path,
                None,
                f"no rigid body {rig.mocap.rigid_body!r}",
                "the rig's mocap rigid body",
            )
        mocap_t = take.t_s + entries["mocap"].clock_offset_s
        pose = interpolate_pose(
            mocap_t, body.position_m, body.quat_xyzw, clock, max_gap("mocap"), stream="mocap"
        )
        mocap_valid = pose.valid
        mocap = np.where(mocap_valid[:, None], np.concatenate([pose.positions, pose.quats_xyzw], axis=1), 0.0)
        gaps += pose.gaps

    logger.info(
        "aligned %s: %d frames at %g Hz, %d gaps", session.root.name, clock.size, config.fps, len(gaps)
    )
    return AlignedSession(
        t_s=clock,
        valid=valid,
        joint_positions=np.where(valid[:, None], q.values, 0.0),
        target_ee=np.where(valid[:, None], ee.values, 0.0),
        hand_targets=np.where(valid[:, None], hand.values, 0.0),
        tactile_forces=np.asarray(tactile.forces[tac.indices], dtype=np.float32),
        glove_deg=glove_deg,
        glove_valid=glove_valid,
        mocap=mocap,
        mocap_valid=mocap_valid,
        cameras=tuple(tracks),
        gaps=tuple(sorted(gaps, key=lambda g: (g.start_s, g.stream))),
    )
