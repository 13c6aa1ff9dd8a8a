"""An episode of the authors' processed layout -> the dataset arrays of ``shape_meta`` (one episode).

Their files already hold the paper's observations (clouds, force image, poses), so nothing is
re-computed from images: clouds are brought to our sizes by FPS, poses to our 6-D form, and what their
layout lacks (hand commands, glove, mocap) is derived or left invalid as docs/formats/authors-layout.md says.
"""

from __future__ import annotations

import logging

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from formats.authors_layout import AuthorsEpisode
from formats.errors import FormatError
from formats.rig import ARM_JOINT_COUNT, FORCE_IMAGE_COLS, FORCE_IMAGE_ROWS, JOINT_COUNT, Rig
from transdex import keys
from transdex.geometry.fps import farthest_point_sample
from transdex.geometry.tactile import image_to_forces
from transdex.geometry.transforms import pose6_from_matrix, pose_matrix, quat_from_rotvec
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.observations import shape_meta, strongest_points
from transdex.robot.assembly import RobotModel

logger = logging.getLogger(__name__)


def episode_arrays(episode: AuthorsEpisode, rig: Rig, config: ConvertConfig) -> dict[str, npt.NDArray]:
    """Every key of ``shape_meta(rig, config)`` as a (T, ...) array, base frame, SI units."""
    _check_rig(rig)
    robot = RobotModel.from_rig(rig)
    q = episode.joint_positions  # (T, 23) rad
    hand = q[:, rig.hand_action_indices]  # (T, 16)
    state_pose = pose6(episode.end_state_pose, rig)
    arm_action = pose6(episode.end_target_pose, rig).astype(np.float32)
    # The authors record no hand command: the next measured hand joints stand for it (last frame: its own).
    hand_action = np.concatenate([hand[1:], hand[-1:]]).astype(np.float32)
    taxel_positions, _ = robot.taxels(q)  # (T, 660, 3) m
    force_image = episode.force_image.astype(np.float32)  # (T, 22, 30, 3) N
    tactile_forces = image_to_forces(force_image, rig.tactile).astype(np.float32)  # (T, 660, 3) N
    count = episode.num_frames
    tactile = [
        tactile_frame(episode.tactile_points[t], taxel_positions[t], tactile_forces[t], rig, config)
        for t in range(count)
    ]
    arrays = {
        keys.GLOBAL_CLOUD_ZARR: np.stack(
            [_global_cloud(c, config.global_points) for c in episode.global_clouds]
        ),
        keys.HAND_OBJECT_CLOUD: np.stack(
            [_sampled(c, config.hand_object_points) for c in episode.hand_object_clouds]
        ),
        keys.HAND_OBJECT_CLOUD_VISION: np.stack(
            [
                _vision_crop(c, red, rig, config.hand_object_points)
                for c, red in zip(episode.hand_object_clouds, episode.tactile_points)
            ]
        ),
        keys.TACTILE_POINTS: np.stack([t[0] for t in tactile]),
        keys.TACTILE_POINTS_MASK: np.stack([t[1] for t in tactile]),
        keys.TACTILE_POINT_FORCES: np.stack([t[2] for t in tactile]),
        keys.TACTILE_FORCES: tactile_forces,
        keys.TAXEL_POSITIONS: taxel_positions.astype(np.float32),
        keys.FORCE_IMAGE: force_image,
        keys.STATE: np.concatenate([state_pose, hand], axis=1).astype(np.float32),
        keys.JOINT_POSITIONS: q.astype(np.float32),
        keys.ARM_ACTION: arm_action,
        keys.HAND_ACTION: hand_action,
        keys.ACTION: np.concatenate([arm_action, hand_action], axis=1),
        keys.GLOVE: np.zeros((count, len(rig.glove.channels)), dtype=np.float32),
        keys.GLOVE_VALID: np.zeros(count, dtype=bool),
        keys.MOCAP: np.zeros((count, 7), dtype=np.float32),
        keys.MOCAP_VALID: np.zeros(count, dtype=bool),
        # Episode seconds, like a session's clock; the recorded start is kept in the episode's extra.
        keys.TIMESTAMP: episode.timestamp_s - episode.timestamp_s[0],
    }
    assert set(arrays) == set(shape_meta(rig, config)), "every declared key is built"
    logger.info("%s: %d frames imported", episode.root.name, count)
    return arrays


def pose6(pose: npt.NDArray[np.float64], rig: Rig) -> npt.NDArray[np.float64]:
    """Our 6-D EE pose (T, 6) from the authors' (T, 6) position + rotation vector or (T, 7) position + xyzw."""
    quat = pose[:, 3:] if pose.shape[1] == 7 else quat_from_rotvec(pose[:, 3:])
    return pose6_from_matrix(pose_matrix(pose[:, :3], quat), rig.ee_reference)


def tactile_frame(
    points: npt.NDArray[np.float32],
    taxel_positions: npt.NDArray[np.float64],
    tactile_forces: npt.NDArray[np.float32],
    rig: Rig,
    config: ConvertConfig,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.float32]]:
    """One frame's red points (K, 3) -> positions (k, 3), mask (k,), forces (k, 3) N, zero-padded to k.

    A red point within half a taxel pitch of a taxel placed by our FK takes that taxel's force from the
    force image; any other keeps zeros (the authors' hand model differs from the rig's). Strongest
    recovered normal force first, then file order, as the pipeline orders its own tactile points.
    """
    k = config.tactile_points
    forces = np.zeros((points.shape[0], 3), dtype=np.float32)
    if points.shape[0]:
        distances = np.linalg.norm(points[:, None, :] - taxel_positions[None, :, :], axis=-1)  # (K, 660)
        nearest = np.argmin(distances, axis=1)
        matched = distances[np.arange(points.shape[0]), nearest] <= 0.5 * min(
            p.pitch_m for p in rig.tactile.pads
        )
        forces[matched] = tactile_forces[nearest[matched]]
    if points.shape[0] > k:
        logger.debug("%d red points, kept %d", points.shape[0], k)
    return strongest_points(points, forces, k)


def _global_cloud(cloud: npt.NDArray[np.float32], count: int) -> npt.NDArray[np.float32]:
    """(count, 6) xyz + rgb in [0, 1] by FPS on xyz; zeros when the frame has no point but red ones."""
    out = np.zeros((count, 6), dtype=np.float32)
    if cloud.shape[0]:
        out[:] = cloud[farthest_point_sample(cloud, count)]
    return out


def _sampled(cloud: npt.NDArray[np.float32], count: int) -> npt.NDArray[np.float32]:
    """(count, 3) by FPS (the reader guarantees at least one point)."""
    return cloud[farthest_point_sample(cloud, count)].astype(np.float32)


def _vision_crop(
    cloud: npt.NDArray[np.float32], red: npt.NDArray[np.float32], rig: Rig, count: int
) -> npt.NDArray[np.float32]:
    """(count, 3): the crop's points farther than half a taxel pitch from every red (tactile) point of the frame,
    by FPS; zeros when nothing else is left."""
    if red.shape[0]:
        distances, _ = cKDTree(red).query(
            cloud, distance_upper_bound=0.5 * min(p.pitch_m for p in rig.tactile.pads)
        )
        cloud = cloud[~np.isfinite(distances)]
    return _sampled(cloud, count) if cloud.shape[0] else np.zeros((count, 3), dtype=np.float32)


def _check_rig(rig: Rig) -> None:
    """The authors' joint vector is the paper's 7 + 16 and their image 22 x 30: the rig must match."""
    hand_at = rig.hand_action_indices.tolist()
    if len(rig.joint_names) != JOINT_COUNT or hand_at != list(range(ARM_JOINT_COUNT, JOINT_COUNT)):
        raise FormatError(
            rig.source_path,
            "joints",
            f"{len(rig.joint_names)} joints, hand_action_joints at q{hand_at}",
            f"{JOINT_COUNT}: 7 arm then the 16 hand joints in order, as the authors' robot_arm_joint",
        )
    if tuple(rig.tactile.image_shape) != (FORCE_IMAGE_ROWS, FORCE_IMAGE_COLS):
        raise FormatError(
            rig.source_path,
            "tactile",
            f"force image {rig.tactile.image_shape}",
            f"({FORCE_IMAGE_ROWS}, {FORCE_IMAGE_COLS}) as the authors' tactile_image",
        )
