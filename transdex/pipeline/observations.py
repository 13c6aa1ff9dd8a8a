"""Per-frame observations of the paper (Sec. III-B.1): global cloud P_g, hand-object cloud P_ho,
tactile points P_ho^t, force image I_f, state s and the two actions.

Everything is in the arm base frame. The wrist camera's cloud is registered onto the table camera's
with ICP to absorb hand-eye calibration error; the correction is re-estimated every
``config.icp_every`` frames and held in between (the error is a fixed offset, not a motion). A builder's
first registration corrects its own frame; each later one runs in a thread beside the rest of the stream's
work and corrects the frames after its own, so a live frame never waits for ICP (``ObservationBuilder``).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from formats.rig import CameraSpec, Rig
from transdex import keys
from transdex.geometry.fps import farthest_point_sample, farthest_point_sample_open3d
from transdex.geometry.pointcloud import DepthBackprojector, crop_box, crop_box_in_frame
from transdex.geometry.registration import register_icp
from transdex.geometry.tactile import forces_to_image
from transdex.geometry.transforms import transform_points
from transdex.pipeline.config import ConvertConfig
from transdex.robot.assembly import RobotModel

BASE = "base"
ICP_DECIMALS = 9
REGISTRATION_MARGIN_M = 0.03  # ICP keeps the table top below the workspace crop


def shape_meta(rig: Rig, config: ConvertConfig) -> dict[str, tuple[tuple[int, ...], str]]:
    """Shape and dtype of every dataset key per frame (the dataset's declared features)."""
    taxels = rig.tactile.taxel_count
    rows, cols = rig.tactile.image_shape
    hand = len(rig.hand_action_joints)
    return {
        keys.GLOBAL_CLOUD_ZARR: ((config.global_points, 6), "float32"),
        keys.HAND_OBJECT_CLOUD: ((config.hand_object_points, 3), "float32"),
        keys.HAND_OBJECT_CLOUD_VISION: ((config.hand_object_points, 3), "float32"),
        keys.TACTILE_POINTS: ((config.tactile_points, 3), "float32"),
        keys.TACTILE_POINTS_MASK: ((config.tactile_points,), "bool"),
        keys.TACTILE_POINT_FORCES: ((config.tactile_points, 3), "float32"),
        keys.TACTILE_FORCES: ((taxels, 3), "float32"),
        keys.TAXEL_POSITIONS: ((taxels, 3), "float32"),
        keys.FORCE_IMAGE: ((rows, cols, 3), "float32"),
        keys.STATE: ((6 + hand,), "float32"),
        keys.JOINT_POSITIONS: ((len(rig.joint_names),), "float32"),
        keys.ARM_ACTION: ((6,), "float32"),
        keys.HAND_ACTION: ((hand,), "float32"),
        keys.ACTION: ((6 + hand,), "float32"),
        keys.GLOVE: ((len(rig.glove.channels),), "float32"),
        keys.GLOVE_VALID: ((), "bool"),
        keys.MOCAP: ((7,), "float32"),
        keys.MOCAP_VALID: ((), "bool"),
        keys.TIMESTAMP: ((), "float64"),
    }


@dataclass(frozen=True)
class CameraFrame:
    """One camera's images for a dataset frame."""

    name: str
    depth_mm: npt.NDArray[np.uint16]  # (H, W)
    color: npt.NDArray[np.uint8]  # (H, W, 3)

    def strided(self, stride: int) -> CameraFrame:
        """Only the pixels a stride-``stride`` back-projection reads, as contiguous copies: the same clouds
        from a ninth of the bytes at stride 3 (what convert sends its workers)."""
        return CameraFrame(
            self.name,
            np.ascontiguousarray(self.depth_mm[::stride, ::stride]),
            np.ascontiguousarray(self.color[::stride, ::stride]),
        )


@dataclass(frozen=True)
class CloudFrame:
    """The clouds of one frame, before they become dataset rows."""

    global_cloud: npt.NDArray[np.float32]  # (p, 6) xyz m + rgb in [0, 1]
    hand_object_cloud: npt.NDArray[np.float32]  # (n, 3) P_ho: the palm-box crop and the tactile points
    hand_object_cloud_vision: npt.NDArray[
        np.float32
    ]  # (n, 3) P_ho^v: the crop alone (the no-tactile ablation's)
    tactile_points: npt.NDArray[np.float32]  # (k, 3), zero rows past the mask
    tactile_points_mask: npt.NDArray[np.bool_]  # (k,)
    tactile_point_forces: npt.NDArray[np.float32]  # (k, 3) [Fx, Fy, Fz] N
    camera_poses: dict[str, npt.NDArray[np.float64]]  # name -> base_from_camera (4, 4), ICP-corrected
    empty: bool  # no depth point survived the crop: the clouds are zeros


class ObservationBuilder:
    """Builds the clouds frame by frame for one rig; holds the per-camera ray grids and the ICP state.

    Frames of a block must be given in time order; a new builder starts from the calibration. Its first
    registration is waited for and corrects that frame (a conversion block's only one); a later one runs in
    a thread while the caller goes on (the live policy's network) and is collected, whatever its timing, at the
    next frame, which it corrects first: the output does not depend on how fast the thread was.
    """

    def __init__(self, rig: Rig, robot: RobotModel, config: ConvertConfig):
        self.rig = rig
        self.robot = robot
        self.config = config
        self.cameras: dict[str, CameraSpec] = {c.name: c for c in rig.cameras}
        self._projectors = {
            c.name: DepthBackprojector.from_intrinsics(c.intrinsics, config.depth_stride) for c in rig.cameras
        }
        self._reference = next((c.name for c in rig.cameras if c.parent == BASE), None)
        self._corrections = {c.name: np.eye(4) for c in rig.cameras}
        self._registered = False
        self._registration: threading.Thread | None = None
        self._estimates: dict[str, npt.NDArray[np.float64]] = {}
        self._failure: BaseException | None = None
        self._link_index = {name: i for i, name in enumerate(robot.link_names)}
        self._ee_index = self._link_index[rig.ee_link]
        self._frames_seen = 0
        self._registration_lo = np.array(config.workspace_lo) - np.array([0.0, 0.0, REGISTRATION_MARGIN_M])

    def camera_poses(self, link_poses: npt.NDArray[np.float64]) -> dict[str, npt.NDArray[np.float64]]:
        """Calibrated base_from_camera (4, 4) of every camera for link poses (L, 4, 4), before ICP."""
        poses = {}
        for name, camera in self.cameras.items():
            parent = np.eye(4) if camera.parent == BASE else link_poses[self._link_index[camera.parent]]
            poses[name] = parent @ camera.parent_from_camera.matrix()
        return poses

    def clouds(
        self,
        images: list[CameraFrame],
        link_poses: npt.NDArray[np.float64],
        taxel_positions: npt.NDArray[np.float64],
        tactile_forces: npt.NDArray[np.float32],
    ) -> CloudFrame:
        """The clouds of one frame from its images (one per camera), link poses (L, 4, 4),
        taxel positions (660, 3) and taxel forces (660, 3)."""
        config = self.config
        poses = self.camera_poses(link_poses)
        points: dict[str, tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]] = {}
        for image in images:
            camera = self.cameras[image.name]
            xyz, pixels = self._projectors[image.name](
                image.depth_mm,
                camera.depth_scale_m,
                min_depth_m=config.min_depth_m,
                max_depth_m=config.max_depth_m,
            )
            rgb = image.color.reshape(-1, 3)[pixels]
            base_xyz = transform_points(poses[image.name], xyz)
            # ICP sees the table too (it pins the vertical); the final crop below removes it.
            keep = crop_box(base_xyz, self._registration_lo, config.workspace_hi)
            points[image.name] = (base_xyz[keep], rgb[keep])

        self._register(points, poses)
        for name, correction in self._corrections.items():
            if name != self._reference and name in points and not np.array_equal(correction, np.eye(4)):
                points[name] = (transform_points(correction, points[name][0]), points[name][1])
                poses[name] = correction @ poses[name]
        self._frames_seen += 1
        for name, (xyz_n, rgb_n) in points.items():
            keep = crop_box(xyz_n, config.workspace_lo, config.workspace_hi)
            points[name] = (xyz_n[keep], rgb_n[keep])

        names = sorted(points)
        xyz = np.concatenate([points[n][0] for n in names]) if names else np.zeros((0, 3), np.float32)
        rgb = np.concatenate([points[n][1] for n in names]) if names else np.zeros((0, 3), np.uint8)
        tactile, mask, point_forces = self.tactile_points(taxel_positions, tactile_forces)

        global_cloud = np.zeros((config.global_points, 6), dtype=np.float32)
        hand_cloud = np.zeros((config.hand_object_points, 3), dtype=np.float32)
        empty = xyz.shape[0] == 0
        if not empty:
            global_cloud[:] = self._sample(
                np.concatenate([xyz, rgb.astype(np.float32) / 255.0], axis=1), config.global_points
            )
        base_from_palm = link_poses[self._ee_index]
        near_hand = xyz[crop_box_in_frame(xyz, base_from_palm, config.hand_box_lo, config.hand_box_hi)]
        hand_points = np.concatenate([near_hand, tactile[mask]])
        if hand_points.shape[0]:
            hand_cloud[:] = self._sample(hand_points, config.hand_object_points)
        vision_cloud = np.zeros_like(hand_cloud)
        if near_hand.shape[0]:
            vision_cloud[:] = self._sample(near_hand, config.hand_object_points)
        return CloudFrame(global_cloud, hand_cloud, vision_cloud, tactile, mask, point_forces, poses, empty)

    def _sample(self, points: npt.NDArray[np.float32], n: int) -> npt.NDArray[np.float32]:
        """``n`` points of (N, C) by FPS on xyz; fewer than ``n`` are repeated (fps.py explains why)."""
        if self.config.fps_backend == "open3d":
            sampled = farthest_point_sample_open3d(points, n)
            return sampled[np.resize(np.arange(len(sampled)), n)]
        return points[farthest_point_sample(points, n)]

    def tactile_points(
        self, taxel_positions: npt.NDArray[np.float64], tactile_forces: npt.NDArray[np.float32]
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.float32]]:
        """Taxels whose normal force exceeds the threshold, strongest first, zero-padded to k.

        Returns positions (k, 3) base frame, mask (k,), forces (k, 3).
        """
        pressed = tactile_forces[:, 2] > self.config.tactile_threshold_n
        return strongest_points(taxel_positions[pressed], tactile_forces[pressed], self.config.tactile_points)

    def _register(
        self, points: dict[str, tuple[np.ndarray, np.ndarray]], poses: dict[str, np.ndarray]
    ) -> None:
        """Collect the last registration; every ``icp_every`` frames start the next (see the class)."""
        self._collect()
        config = self.config
        if not config.icp or self._reference is None or self._frames_seen % config.icp_every:
            return
        target = points.get(self._reference, (np.zeros((0, 3)),))[0]
        pairs = [
            (name, source, target, self._corrections[name])
            for name, (source, _) in points.items()
            if name != self._reference
            and len(source) >= config.icp_min_points
            and len(target) >= config.icp_min_points
        ]
        if not pairs:
            return
        if not self._registered:
            self._registered = True
            self._estimate(pairs)
            self._collect()
            return
        # Not a daemon: open3d's C++ must not be running when the interpreter finalises.
        self._registration = threading.Thread(target=self._estimate, args=(pairs,), name="icp")
        self._registration.start()

    def _estimate(self, pairs: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]) -> None:
        """ICP of each (camera, source, target, init) into ``_estimates``; an error is kept for ``_collect``
        to raise in the caller's thread."""
        try:
            for name, source, target, init in pairs:
                result = register_icp(
                    source,
                    target,
                    init=init,
                    voxel_m=self.config.icp_voxel_m,
                    max_correspondence_m=self.config.icp_max_correspondence_m,
                )
                if result.converged:
                    # open3d's ICP sums in parallel, so its last bits vary run to run; rounding to 1e-9
                    # (a nanometre, a nanoradian) makes the output bytes reproducible.
                    self._estimates[name] = np.round(result.target_from_source, ICP_DECIMALS)
        except BaseException as error:
            self._failure = error

    def _collect(self) -> None:
        """Wait for the registration in flight, if any, and take up its corrections."""
        if self._registration is not None:
            self._registration.join()
            self._registration = None
        if self._failure is not None:
            failure, self._failure = self._failure, None
            raise failure
        self._corrections.update(self._estimates)
        self._estimates = {}


def block_clouds(
    rig: Rig,
    robot: RobotModel,
    config: ConvertConfig,
    images: list[list[CameraFrame]],
    link_poses: np.ndarray,
    taxel_positions: np.ndarray,
    tactile_forces: np.ndarray,
) -> list[CloudFrame]:
    """Clouds of one block of frames, starting from the calibration: convert's unit of work, run in its
    workers (images may be given as ``CameraFrame.strided(config.depth_stride)``)."""
    builder = ObservationBuilder(rig, robot, config)
    return [
        builder.clouds(images[i], link_poses[i], taxel_positions[i], tactile_forces[i])
        for i in range(len(images))
    ]


def strongest_points(
    positions: npt.NDArray[np.floating], forces: npt.NDArray[np.floating], k: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.float32]]:
    """The k points (M, 3) of strongest normal force (M, 3), zero-padded: positions (k, 3), mask (k,), forces (k, 3).

    Strongest first; ties keep the input order, so the choice is deterministic.
    """
    order = np.argsort(-forces[:, 2], kind="stable")[:k]
    kept_positions = np.zeros((k, 3), dtype=np.float32)
    kept_forces = np.zeros((k, 3), dtype=np.float32)
    mask = np.zeros(k, dtype=bool)
    kept_positions[: order.size] = positions[order]
    kept_forces[: order.size] = forces[order]
    mask[: order.size] = True
    return kept_positions, mask, kept_forces


def state_and_actions(
    rig: Rig,
    robot: RobotModel,
    joint_positions: npt.NDArray[np.float64],
    target_ee: npt.NDArray[np.float64],
    hand_targets: npt.NDArray[np.float64],
) -> dict[str, npt.NDArray[np.float32]]:
    """State s (T, 22) (``states``) and the actions from the commands."""
    arm_action = target_ee.astype(np.float32)
    hand_action = hand_targets.astype(np.float32)
    return {
        keys.STATE: states(rig, robot, joint_positions),
        keys.JOINT_POSITIONS: joint_positions.astype(np.float32),
        keys.ARM_ACTION: arm_action,
        keys.HAND_ACTION: hand_action,
        keys.ACTION: np.concatenate([arm_action, hand_action], axis=1),
    }


def states(rig: Rig, robot: RobotModel, joint_positions: npt.NDArray[np.float64]) -> npt.NDArray[np.float32]:
    """State s (T, 22) = FK EE pose (6) + measured hand joints (16) from joint positions (T, 23)."""
    ee = robot.ee_pose6(joint_positions)
    return np.concatenate([ee, joint_positions[:, rig.hand_action_indices]], axis=1).astype(np.float32)


def force_images(rig: Rig, tactile_forces: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """(T, 22, 30, 3) force images from taxel forces (T, 660, 3)."""
    return forces_to_image(tactile_forces, rig.tactile).astype(np.float32)
