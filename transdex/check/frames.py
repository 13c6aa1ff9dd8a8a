"""What the session checks read: a session aligned as `convert` aligns it, and a sample of its frames
with each camera's points in the base frame (placed by the calibration) beside the hand posed by FK.

The hand's surface is sampled once over its collision shapes (the same shapes the simulator renders and
a real hand's URDF describes) in the link frames, then moved by each frame's link poses.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from formats.camera_bag import open_camera_bag
from formats.rig import CameraSpec, Rig, read_rig
from formats.session import Session
from transdex.check.config import CheckConfig
from transdex.corpus.sampling import LinkSurfacePool, transform_by_link
from transdex.geometry.pointcloud import DepthBackprojector, crop_box_in_frame
from transdex.geometry.transforms import transform_points
from transdex.pipeline.convert import CameraImages
from transdex.pipeline.observations import ObservationBuilder
from transdex.pipeline.streams import AlignedSession, align_session
from transdex.robot.assembly import RobotModel
from transdex.robot.urdf import Link


class HandSurface:
    """Points on the hand's collision shapes, each fixed in its link; ``posed`` moves them by FK."""

    def __init__(self, robot: RobotModel, count: int, rng: np.random.Generator):
        hand_links = _descendants(robot, robot.rig.ee_link)
        links = [Link(name, robot.geometries[name]) for name in hand_links if robot.geometries.get(name)]
        self.pool = LinkSurfacePool.build(links, count, rng)
        self._tree_index = np.array([robot.link_names.index(name) for name in self.pool.link_names])

    def posed(self, link_poses: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """(P, 3) base-frame points for one frame's link poses (L, 4, 4)."""
        return transform_by_link(link_poses[self._tree_index], self.pool.link_index, self.pool.points)


def _descendants(robot: RobotModel, root: str) -> list[str]:
    """``root`` and every link below it in the tree (the hand, for the EE link)."""
    parent = robot.tree.parent
    inside = {robot.link_names.index(root)}
    for i in range(len(robot.link_names)):  # tree order: a parent comes before its children
        if i and int(parent[i]) in inside:
            inside.add(i)
    return [robot.link_names[i] for i in sorted(inside)]


@dataclass(frozen=True)
class CameraFrames:
    """One camera at the sampled frames."""

    spec: CameraSpec
    base_from_camera: npt.NDArray[np.float64]  # (S, 4, 4) calibrated (no ICP)
    depth: list[npt.NDArray[np.uint16]]  # S images (H, W), depth units
    points: list[npt.NDArray[np.float32]]  # S clouds (N, 3), base frame, depth within the conversion's range


@dataclass(frozen=True)
class SessionFrames:
    """A session aligned on the dataset clock and its ``frames`` sample, with everything the checks share."""

    session: Session
    rig: Rig
    robot: RobotModel
    config: CheckConfig
    aligned: AlignedSession
    frames: npt.NDArray[np.int64]  # (S,) indices into the aligned clock
    link_poses: npt.NDArray[np.float64]  # (S, L, 4, 4)
    hand: HandSurface
    hand_points: list[npt.NDArray[np.float64]]  # S (P, 3) FK hand surfaces, base frame
    hand_trees: list[cKDTree]  # their KD-trees
    taxel_positions: npt.NDArray[np.float64]  # (S, 660, 3) base frame
    forces: npt.NDArray[np.float32]  # (S, 660, 3) N
    cameras: dict[str, CameraFrames]

    @property
    def t_s(self) -> npt.NDArray[np.float64]:
        """(S,) session times of the sampled frames."""
        return self.aligned.t_s[self.frames]

    def base_from_palm(self, sample: int) -> npt.NDArray[np.float64]:
        """(4, 4) pose of the EE link (the hand-object crop's frame) at sample ``sample``."""
        return self.link_poses[sample, self.robot.link_names.index(self.rig.ee_link)]

    def hand_box_points(self, camera: str, sample: int) -> npt.NDArray[np.float32]:
        """(N, 3) points of ``camera`` at ``sample`` inside the hand-object crop box (hand and object)."""
        points = self.cameras[camera].points[sample]
        convert = self.config.convert
        return points[
            crop_box_in_frame(points, self.base_from_palm(sample), convert.hand_box_lo, convert.hand_box_hi)
        ]

    def hand_distances(self, points: npt.NDArray[np.floating], sample: int) -> npt.NDArray[np.float64]:
        """(N,) distance (m) of each point to the FK hand surface at ``sample``."""
        return self.hand_trees[sample].query(points)[0] if len(points) else np.zeros(0)

    def object_points_of(self, camera: str, sample: int) -> npt.NDArray[np.float32]:
        """(N, 3) points of ``camera`` in the hand-object box that are not the hand (farther than the
        clearance from its FK surface) and above the table: what the camera sees of the object."""
        points = self.hand_box_points(camera, sample)
        # Above the table as the workspace crop's floor cuts it: the table under the hand is no object.
        above = points[:, 2] > self.config.convert.workspace_lo[2]
        return points[above & (self.hand_distances(points, sample) > self.config.object_clearance_mm / 1000)]

    def object_points(self, sample: int) -> npt.NDArray[np.float32]:
        """(N, 3) object points of every camera at ``sample``."""
        clouds = [self.object_points_of(name, sample) for name in self.cameras]
        return np.concatenate(clouds) if clouds else np.zeros((0, 3), np.float32)


def load_frames(session: Session, config: CheckConfig) -> SessionFrames:
    """Align ``session`` and read its sampled frames (images of every camera, one pass per bag)."""
    rig = read_rig(session.rig_path)
    robot = RobotModel.from_rig(rig)
    convert = config.convert
    with contextlib.ExitStack() as stack:
        bags = {
            c.name: stack.enter_context(open_camera_bag(session.streams[f"camera/{c.name}"]))
            for c in rig.cameras
            if f"camera/{c.name}" in session.streams
        }
        aligned = align_session(session, rig, convert, bags)
        valid = np.flatnonzero(aligned.valid)
        frames = valid[np.unique(np.linspace(0, len(valid) - 1, config.frames).round().astype(np.int64))]
        link_poses = robot.link_poses(aligned.joint_positions[frames])
        builder = ObservationBuilder(rig, robot, convert)
        poses = [builder.camera_poses(p) for p in link_poses]
        cameras = {}
        for track in aligned.cameras:
            spec = builder.cameras[track.name]
            images = CameraImages(
                bags[track.name], track.depth_indices[frames], track.color_indices[frames], track.name
            )
            depth = [np.array(images.frame(i).depth_mm) for i in range(len(frames))]
            project = DepthBackprojector.from_intrinsics(spec.intrinsics, convert.depth_stride)
            base_from_camera = np.stack([p[track.name] for p in poses])
            points = [
                transform_points(
                    pose,
                    project(
                        image,
                        spec.depth_scale_m,
                        min_depth_m=convert.min_depth_m,
                        max_depth_m=convert.max_depth_m,
                    )[0],
                ).astype(np.float32)
                for pose, image in zip(base_from_camera, depth, strict=True)
            ]
            cameras[track.name] = CameraFrames(spec, base_from_camera, depth, points)
    hand = HandSurface(robot, config.hand_surface_points, np.random.default_rng(config.seed))
    taxel_positions, _ = robot.taxel_model.taxels(link_poses)
    hand_points = [hand.posed(p) for p in link_poses]
    return SessionFrames(
        session=session,
        rig=rig,
        robot=robot,
        config=config,
        aligned=aligned,
        frames=frames,
        link_poses=link_poses,
        hand=hand,
        hand_points=hand_points,
        hand_trees=[cKDTree(points) for points in hand_points],
        taxel_positions=taxel_positions,
        forces=aligned.tactile_forces[frames],
        cameras=cameras,
    )
