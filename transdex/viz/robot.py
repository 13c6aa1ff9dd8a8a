"""The robot in a Rerun recording: one entity per link posed by forward kinematics, its collision shapes,
and its joint and action time series.

Entity paths follow the transform tree: ``world/robot/<link>`` holds the link's base-frame pose
(``Transform3D`` over time), ``world/robot/<link>/collision_<i>`` one collision shape (static, placed by
the URDF origin). Capsules, boxes, cylinders and spheres are drawn as Rerun primitives; meshes (the arm's
STL files) as ``Asset3D`` from their files, about 0.8 MB for the iiwa.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import rerun as rr

from transdex import keys
from transdex.geometry.transforms import quat_from_matrix
from transdex.robot.assembly import RobotModel
from transdex.robot.urdf import Geometry
from transdex.viz.recording import log_series

logger = logging.getLogger(__name__)

WORLD = "world"  # the robot base frame, z up
ROBOT = f"{WORLD}/robot"
SERIES = "series"  # root of every time series
LINK_COLOR = (170, 175, 185)
PAD_COLOR = (230, 140, 60)  # the tactile modules (boxes on the hand segments)
EE_POSE_NAMES = ("x", "y", "z", "rx", "ry", "rz")  # 6-D EE pose: position m, rotation vector rad
FK_BLOCK_FRAMES = 4096  # frames of forward kinematics at a time: (4096, L, 4, 4) float64 is about 17 MB


def link_entity(link: str) -> str:
    """Entity path of a robot link."""
    return f"{ROBOT}/{link}"


def log_world() -> None:
    """The base frame's axes convention (z up, right-handed), static."""
    rr.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)


def _mesh_path(model: RobotModel, filename: str) -> Path | None:
    """A mesh file named in the arm or hand URDF, resolved against that URDF's folder (None if absent)."""
    candidate = Path(filename)
    folders = [model.arm_path.parent] + ([model.hand_path.parent] if model.hand_path is not None else [])
    for path in [candidate] if candidate.is_absolute() else [folder / candidate for folder in folders]:
        if path.is_file():
            return path
    return None


def _log_geometry(
    entity: str, geometry: Geometry, model: RobotModel, meshes: bool, on_pad_link: bool
) -> None:
    pose = geometry.link_from_geometry
    size = geometry.size
    # A box on a link that carries a tactile pad is that pad's module (docs/rig.md).
    color = PAD_COLOR if geometry.kind == "box" and on_pad_link else LINK_COLOR
    if geometry.kind == "capsule":
        # URDF capsules are centred on their origin; Rerun's start there and run along +z.
        shape = rr.Capsules3D(
            lengths=[size[1]], radii=[size[0]], translations=[[0.0, 0.0, -size[1] / 2]], colors=[color]
        )
    elif geometry.kind == "box":
        shape = rr.Boxes3D(half_sizes=[np.asarray(size) / 2], colors=[color], fill_mode="solid")
    elif geometry.kind == "cylinder":
        shape = rr.Cylinders3D(lengths=[size[1]], radii=[size[0]], colors=[color])
    elif geometry.kind == "sphere":
        shape = rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode="solid")
    else:
        path = _mesh_path(model, geometry.mesh_filename or "") if meshes else None
        if path is None:
            return
        shape = rr.Asset3D(path=path, albedo_factor=LINK_COLOR)
    scale = size if geometry.kind == "mesh" else None
    rr.log(
        entity, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3], scale=scale), shape, static=True
    )


def log_robot_shapes(model: RobotModel, meshes: bool = True) -> None:
    """Every link's collision shapes, static, under the link's entity; ``meshes=False`` leaves out mesh files."""
    pad_links = {pad.link for pad in model.rig.tactile.pads}
    for link, geometries in sorted(model.link_geometries().items()):
        for i, geometry in enumerate(geometries):
            _log_geometry(f"{link_entity(link)}/collision_{i}", geometry, model, meshes, link in pad_links)


def link_pose_blocks(model: RobotModel, q: npt.NDArray[np.floating]) -> npt.NDArray[np.float64]:
    """Base-frame link poses (F, L, 4, 4) for joints q (F, 23) rad, computed block by block."""
    blocks = [
        model.link_poses(q[start : start + FK_BLOCK_FRAMES]) for start in range(0, len(q), FK_BLOCK_FRAMES)
    ]
    return np.concatenate(blocks) if blocks else np.zeros((0, len(model.link_names), 4, 4))


def log_transforms(entity: str, poses: npt.NDArray[np.floating], indexes: list[rr.TimeColumn]) -> None:
    """Poses (F, 4, 4) of ``entity`` relative to its parent, one per row of ``indexes``, sent in bulk."""
    rr.send_columns(
        entity,
        indexes=indexes,
        columns=rr.Transform3D.columns(
            translation=poses[:, :3, 3], quaternion=quat_from_matrix(poses[:, :3, :3])
        ),
    )


def log_robot_motion(
    model: RobotModel, q: npt.NDArray[np.floating], indexes: list[rr.TimeColumn]
) -> npt.NDArray[np.float64]:
    """Pose every link by forward kinematics of q (F, 23) rad; returns the link poses (F, L, 4, 4)."""
    poses = link_pose_blocks(model, np.asarray(q, dtype=np.float64))
    for i, link in enumerate(model.link_names):
        log_transforms(link_entity(link), poses[:, i], indexes)
    logger.debug("posed %d links over %d frames", len(model.link_names), len(q))
    return poses


def log_joint_series(
    entity: str, joint_names: Sequence[str], values: npt.ArrayLike, indexes: list[rr.TimeColumn]
) -> None:
    """Joint angles (F, J) rad as one line per joint at ``series/<entity>``."""
    log_series(f"{SERIES}/{entity}", joint_names, values, indexes)


def log_action_series(
    arm_action: npt.ArrayLike | None,
    hand_action: npt.ArrayLike | None,
    hand_joint_names: Sequence[str],
    indexes: list[rr.TimeColumn],
    prefix: str = "",
) -> None:
    """Arm actions (F, 6) and hand actions (F, 16) at ``series/<prefix>arm_action`` and ``.../hand_action``."""
    if arm_action is not None:
        log_series(f"{SERIES}/{prefix}{keys.ARM_ACTION}", EE_POSE_NAMES, arm_action, indexes)
    if hand_action is not None:
        log_series(f"{SERIES}/{prefix}{keys.HAND_ACTION}", hand_joint_names, hand_action, indexes)
