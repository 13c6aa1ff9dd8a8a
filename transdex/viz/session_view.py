"""A Rerun view of a raw session, before conversion: every stream on its own timestamps.

Example::

    from transdex.viz.session_view import write_session_view
    write_session_view("samples/session_pour", "session.rrd")   # then: rerun session.rrd

Times are session seconds (device time + the manifest's clock offset) on the ``session_time`` timeline.
What is logged, by stream:

- robot: the links posed by FK of the measured joints (``world/robot/<link>``), measured joints,
  commanded hand joints and commanded EE pose as series (``series/joint_positions``,
  ``series/hand_targets``, ``series/target_ee``);
- ``camera/<name>``: a frustum (``Pinhole``) at ``world/camera/<name>``, static in the base frame or
  moving with its link's FK, with ``depth`` (``DepthImage``, meter = 1 / depth scale) and ``color``;
- mocap: the wrist rigid body in Motive's world (``world/mocap/<body>``; its axes vanish on occluded
  frames) and its whole path as a trail broken at the occlusions (``world/mocap/trail``);
- glove: the 20 Manus channels in degrees (``series/glove``);
- tactile: each pad's force image (``tactile/<pad>``, |F| per taxel, black 0 to yellow at the top of the normal-force range) and
  the magnitude of each pad's resultant force (``series/tactile_total_force``, N).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import numpy.typing as npt
import rerun as rr

from formats.camera_bag import open_camera_bag
from formats.errors import FormatError
from formats.manus_csv import read_manus_csv
from formats.motive_csv import read_motive_csv
from formats.rig import Rig, read_rig
from formats.robot_stream import read_robot_stream
from formats.session import Session, read_session, session_checksum
from formats.tactile_stream import read_tactile_stream
from transdex import keys
from transdex.geometry.tactile import forces_to_image
from transdex.robot.assembly import RobotModel
from transdex.viz.blueprints import CAMERA_ROOT, TACTILE_ROOT, session_blueprint
from transdex.viz.recording import (
    force_image_colors,
    log_image_columns,
    log_series,
    open_recording,
    recording_id,
    set_time,
    time_columns,
)
from transdex.viz.robot import (
    EE_POSE_NAMES,
    SERIES,
    WORLD,
    log_joint_series,
    log_robot_motion,
    log_robot_shapes,
    log_transforms,
    log_world,
)

logger = logging.getLogger(__name__)

MOCAP = f"{WORLD}/{keys.MOCAP}"
TOTAL_FORCE = "tactile_total_force"
HAND_TARGETS = "hand_targets"  # robot CSV: commanded hand joints
TARGET_EE = "target_ee"  # robot CSV: commanded EE pose
FRUSTUM_DEPTH_M = 0.1  # where the frustum's image plane is drawn in 3-D
MOCAP_AXIS_LENGTH_M = 0.08
TACTILE_BLOCK_FRAMES = 2048  # tactile frames turned into images at a time (memory bound)


def write_session_view(session_dir: str | Path, out_rrd: str | Path, *, meshes: bool = True) -> Path:
    """Write a Rerun view of the raw session in ``session_dir`` to ``out_rrd``; returns ``out_rrd``.

    ``meshes=False`` leaves out the arm's mesh files (smaller file, boxes and capsules of the hand only).
    """
    session = read_session(session_dir)
    rig = read_rig(session.rig_path)
    model = RobotModel.from_rig(rig)
    series = [
        name
        for stream, names in (
            (keys.STREAM_ROBOT, (keys.JOINT_POSITIONS, HAND_TARGETS, TARGET_EE)),
            (keys.STREAM_GLOVE, (keys.GLOVE,)),
            (keys.STREAM_TACTILE, (TOTAL_FORCE,)),
        )
        if stream in session.streams
        for name in names
    ]
    pads = [pad.name for pad in rig.tactile.pads] if keys.STREAM_TACTILE in session.streams else []
    blueprint = session_blueprint(session.camera_names, pads, series)
    out_rrd = Path(out_rrd)
    with open_recording(out_rrd, recording_id("session", session_checksum(session)), blueprint):
        log_world()
        log_robot_shapes(model, meshes)
        robot_t, link_poses = (
            log_robot_stream(session, rig, model) if keys.STREAM_ROBOT in session.streams else (None, None)
        )
        if keys.STREAM_MOCAP in session.streams:
            log_mocap_stream(session, rig)
        if keys.STREAM_GLOVE in session.streams:
            log_glove_stream(session)
        if keys.STREAM_TACTILE in session.streams:
            log_tactile_stream(session, rig)
        # Images last: a viewer reading the file in order shows every small stream before the bulk arrives.
        for name in session.camera_names:
            log_camera_stream(session, rig, model, name, robot_t, link_poses)
    logger.info("session view of %s: %d streams", session.root.name, len(session.streams))
    return out_rrd


def log_robot_stream(
    session: Session, rig: Rig, model: RobotModel
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Links from FK of the measured joints, and the joint and command series; returns (robot times (N,) s,
    link poses (N, L, 4, 4))."""
    entry = session.streams[keys.STREAM_ROBOT]
    log = read_robot_stream(entry, rig)
    t_s = log.t_s + entry.clock_offset_s
    indexes = time_columns(session_time_s=t_s)
    poses = log_robot_motion(model, log.joint_positions, indexes)
    log_joint_series(keys.JOINT_POSITIONS, log.joint_names, log.joint_positions, indexes)
    log_joint_series(HAND_TARGETS, log.hand_joint_names, log.hand_targets, indexes)
    log_series(f"{SERIES}/{TARGET_EE}", EE_POSE_NAMES, log.target_ee, indexes)
    return t_s, poses


def log_camera_stream(
    session: Session,
    rig: Rig,
    model: RobotModel,
    name: str,
    robot_t: npt.NDArray[np.float64] | None,
    link_poses: npt.NDArray[np.float64] | None,
) -> None:
    """Frustum, pose, depth and color images of camera ``name`` on its own timestamps."""
    entry = session.streams[f"{keys.CAMERA_STREAM_PREFIX}{name}"]
    spec = next((camera for camera in rig.cameras if camera.name == name), None)
    if spec is None:
        raise FormatError(
            session.manifest_path,
            f"streams.{entry.name}",
            f"camera {name!r} is not in the rig",
            f"one of {[camera.name for camera in rig.cameras]}",
        )
    entity = f"{CAMERA_ROOT}/{name}"
    parent_from_camera = spec.parent_from_camera.matrix()
    if spec.parent == "base":
        rr.log(
            entity,
            rr.Transform3D(translation=parent_from_camera[:3, 3], mat3x3=parent_from_camera[:3, :3]),
            static=True,
        )
    elif robot_t is not None and link_poses is not None:
        base_from_parent = link_poses[:, model.link_names.index(spec.parent)]
        log_transforms(entity, base_from_parent @ parent_from_camera, time_columns(session_time_s=robot_t))
    else:
        logger.warning(
            "%s: no robot stream, so camera %r on link %r is left at the base",
            session.root.name,
            name,
            spec.parent,
        )
    with open_camera_bag(entry) as bag:
        k = bag.intrinsics
        rr.log(
            entity,
            rr.Pinhole(
                focal_length=[k.fx, k.fy],
                principal_point=[k.cx, k.cy],
                width=k.width,
                height=k.height,
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=FRUSTUM_DEPTH_M,
            ),
            static=True,
        )
        meter = 1.0 / bag.depth_scale_m  # depth units per metre
        for t_s, depth in bag.iter_depth():
            set_time(session_time_s=t_s + entry.clock_offset_s)
            rr.log(f"{entity}/depth", rr.DepthImage(depth, meter=meter))
        for t_s, color in bag.iter_color():
            set_time(session_time_s=t_s + entry.clock_offset_s)
            rr.log(f"{entity}/color", rr.Image(color, color_model="RGB"))
        logger.debug(
            "camera %s: %d depth, %d color frames", name, len(bag.depth_stamps_s), len(bag.color_stamps_s)
        )


def _valid_runs(valid: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """[start, stop) of each run of True in ``valid`` (N,)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], valid.astype(np.int8), [0]])))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True))


def log_mocap_stream(session: Session, rig: Rig) -> None:
    """The wrist rigid body's pose in Motive's world, hidden while occluded, and its trail with gaps."""
    entry = session.streams[keys.STREAM_MOCAP]
    take = read_motive_csv(entry.path)
    body = take.rigid_bodies.get(rig.mocap.rigid_body)
    if body is None:
        raise FormatError(
            entry.path, None, f"no rigid body {rig.mocap.rigid_body!r}", "the rig's mocap rigid body"
        )
    base_from_mocap = rig.mocap.base_from_mocap.matrix()
    rr.log(
        MOCAP, rr.Transform3D(translation=base_from_mocap[:3, 3], mat3x3=base_from_mocap[:3, :3]), static=True
    )
    t_s = take.t_s + entry.clock_offset_s
    valid = np.isfinite(body.position_m).all(axis=1) & np.isfinite(body.quat_xyzw).all(axis=1)
    entity = f"{MOCAP}/{body.name}"
    if valid.any():
        rr.send_columns(
            entity,
            indexes=time_columns(session_time_s=t_s[valid]),
            columns=rr.Transform3D.columns(
                translation=body.position_m[valid], quaternion=body.quat_xyzw[valid]
            ),
        )
    # Occluded frames keep the last pose but draw no axes: the gap shows in the 3-D view.
    rr.send_columns(
        entity,
        indexes=time_columns(session_time_s=t_s),
        columns=rr.TransformAxes3D.columns(axis_length=np.where(valid, MOCAP_AXIS_LENGTH_M, 0.0)),
    )
    strips = [body.position_m[start:stop] for start, stop in _valid_runs(valid)]
    rr.log(f"{MOCAP}/trail", rr.LineStrips3D(strips, colors=[(90, 200, 250)], radii=0.002), static=True)
    log_series(
        f"{SERIES}/{keys.MOCAP_VALID}",
        [keys.MOCAP_VALID],
        valid.astype(np.float64),
        time_columns(session_time_s=t_s),
    )


def log_glove_stream(session: Session) -> None:
    """The 20 Manus ergonomics channels (degrees) as series."""
    entry = session.streams[keys.STREAM_GLOVE]
    glove = read_manus_csv(entry.path)
    log_series(
        f"{SERIES}/{keys.GLOVE}",
        glove.channels,
        glove.values_deg,
        time_columns(session_time_s=glove.t_s + entry.clock_offset_s),
    )


def log_tactile_stream(session: Session, rig: Rig) -> None:
    """Each pad's force image and the magnitude of its resultant force, on the tactile timestamps."""
    entry = session.streams[keys.STREAM_TACTILE]
    log = read_tactile_stream(entry, rig)
    layout = rig.tactile
    t_s = log.t_s + entry.clock_offset_s
    starts = np.cumsum([0] + [pad.taxel_count for pad in layout.pads])
    totals = np.empty((len(t_s), len(layout.pads)))
    for first in range(0, len(t_s), TACTILE_BLOCK_FRAMES):
        block = slice(first, first + TACTILE_BLOCK_FRAMES)
        forces = np.asarray(log.forces[block])
        rgb = force_image_colors(
            forces_to_image(forces, layout), float(layout.force_ranges[2, 1])
        )  # (B, 22, 30, 3)
        indexes = time_columns(session_time_s=t_s[block])
        for i, pad in enumerate(layout.pads):
            pixels = rgb[
                :, pad.image_row : pad.image_row + pad.rows, pad.image_col : pad.image_col + pad.cols
            ]
            log_image_columns(f"{TACTILE_ROOT}/{pad.name}", pixels, indexes)
            totals[block, i] = np.linalg.norm(
                forces[:, starts[i] : starts[i + 1]].sum(axis=1, dtype=np.float64), axis=-1
            )
    log_series(
        f"{SERIES}/{TOTAL_FORCE}", [pad.name for pad in layout.pads], totals, time_columns(session_time_s=t_s)
    )
