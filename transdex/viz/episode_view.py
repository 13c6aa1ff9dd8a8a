"""A Rerun view of one episode of a converted dataset, optionally beside a policy's predictions.

Example::

    from transdex.viz.episode_view import write_episode_view
    write_episode_view("pour.zarr", 0, "episode.rrd")                                   # recorded data
    write_episode_view("pour.zarr", 0, "episode.rrd", policy_checkpoint="policy.pt")    # + predicted chunks

Two timelines: ``frame`` (the dataset frame index, as in ``data/<key>[frame]``) and ``session_time``
(the frame's ``timestamp``, session seconds). Logged per frame, in bulk: ``world/global_cloud`` (its
colours), ``world/hand_object_cloud``, ``world/tactile_points`` (coloured by force magnitude), the
robot links from FK of ``joint_positions``, each pad's force image (``tactile/<pad>``) and the series
``series/{joint_positions, state, arm_action, hand_action}``. With a policy checkpoint the policy is
stepped through the episode (``transdex.inference.Policy``, a chunk every pred_T frames): each chunk's
future EE positions are drawn at ``world/policy/arm_action`` beside the recorded ones
(``world/recorded/arm_action``), and the predicted actions, laid end to end, as
``series/policy/{arm_action, hand_action}``.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError, TransDexError
from formats.rig import Rig
from transdex import keys
from transdex.robot.assembly import RobotModel
from transdex.viz.blueprints import TACTILE_ROOT, episode_blueprint
from transdex.viz.recording import (
    force_image_colors,
    log_image_columns,
    log_series,
    open_recording,
    recording_id,
    scalar_colors,
    set_time,
    time_columns,
)
from transdex.viz.robot import (
    EE_POSE_NAMES,
    SERIES,
    WORLD,
    log_action_series,
    log_joint_series,
    log_robot_motion,
    log_robot_shapes,
    log_world,
)

logger = logging.getLogger(__name__)

ACTION_KEYS = (keys.ACTION, keys.ARM_ACTION, keys.HAND_ACTION)  # targets: never shown to the policy
HAND_OBJECT_COLOR = (240, 160, 40)
RECORDED_COLOR = (60, 200, 90)
POLICY_COLOR = (230, 60, 200)
POINT_RADIUS_M = 0.003
TACTILE_RADIUS_M = 0.004


def _load_policy(checkpoint: Path, device: str) -> Any:
    try:
        from transdex.inference import Policy
    except ImportError:
        raise TransDexError(
            "policy module transdex.inference is unavailable, expected it to show a policy"
        ) from None
    return Policy.from_checkpoint(checkpoint, device=device)


def write_episode_view(
    dataset_path: str | Path,
    episode: int,
    out_rrd: str | Path,
    policy_checkpoint: str | Path | None = None,
    *,
    device: str = "cpu",
    meshes: bool = True,
) -> Path:
    """Write a Rerun view of episode ``episode`` of the dataset at ``dataset_path`` to ``out_rrd``; returns it.

    ``policy_checkpoint``: a policy checkpoint (``transdex.inference.save_policy``) whose predicted
    chunks are shown beside the recorded actions, computed on ``device``.
    """
    reader = DatasetReader.open(dataset_path)
    if not 0 <= episode < reader.num_episodes:
        raise ConfigError(
            "episode", f"{episode}, expected 0 <= episode < {reader.num_episodes} ({reader.path.name})"
        )
    policy = _load_policy(Path(policy_checkpoint), device) if policy_checkpoint is not None else None
    rig = reader.rig()
    model = RobotModel.from_rig(rig)
    frames = reader.episode_slice(episode)
    data = reader.get_episode(episode)
    session_time = data[keys.TIMESTAMP] if keys.TIMESTAMP in data else None
    indexes = time_columns(np.arange(frames.start, frames.stop), session_time)
    policy_digest = (
        hashlib.sha256(Path(policy_checkpoint).read_bytes()).hexdigest() if policy_checkpoint else ""
    )
    identity = recording_id(
        "episode", reader.path.name, episode, reader.episodes[episode].source_checksum, policy_digest
    )
    blueprint = episode_blueprint([pad.name for pad in rig.tactile.pads], with_policy=policy is not None)
    out_rrd = Path(out_rrd)
    with open_recording(out_rrd, identity, blueprint):
        log_world()
        log_robot_shapes(model, meshes)
        log_clouds(data, indexes)
        log_tactile(data, rig, indexes)
        if keys.JOINT_POSITIONS in data:
            log_robot_motion(model, data[keys.JOINT_POSITIONS], indexes)
        log_episode_series(data, rig, indexes)
        if policy is not None:
            log_policy(policy, data, rig, indexes)
    logger.info("episode view of %s episode %d: %d frames", reader.path.name, episode, len(indexes[0].times))
    return out_rrd


def _log_points(
    entity: str,
    positions: npt.NDArray[np.floating],
    counts: npt.NDArray[np.int64],
    indexes: list[rr.TimeColumn],
    colors: npt.NDArray[np.uint8] | None = None,
) -> None:
    """Clouds of ``counts`` (F,) points each, concatenated in ``positions`` (sum counts, 3), sent in bulk."""
    rr.send_columns(
        entity,
        indexes=indexes,
        columns=rr.Points3D.columns(positions=positions, colors=colors).partition(counts),
    )


def log_clouds(data: dict[str, np.ndarray], indexes: list[rr.TimeColumn]) -> None:
    """The global cloud in its own colours and the hand-object cloud, every frame."""
    if keys.GLOBAL_CLOUD_ZARR in data:
        cloud = np.asarray(data[keys.GLOBAL_CLOUD_ZARR])  # (T, p, 6): xyz m, rgb in [0, 1]
        count = np.full(len(cloud), cloud.shape[1])
        rr.log(f"{WORLD}/{keys.GLOBAL_CLOUD}", rr.Points3D.from_fields(radii=POINT_RADIUS_M), static=True)
        colors = (np.clip(cloud[..., 3:6], 0.0, 1.0) * 255).round().astype(np.uint8).reshape(-1, 3)
        _log_points(f"{WORLD}/{keys.GLOBAL_CLOUD}", cloud[..., :3].reshape(-1, 3), count, indexes, colors)
    if keys.HAND_OBJECT_CLOUD in data:
        cloud = np.asarray(data[keys.HAND_OBJECT_CLOUD])  # (T, n, 3)
        entity = f"{WORLD}/{keys.HAND_OBJECT_CLOUD}"
        rr.log(entity, rr.Points3D.from_fields(colors=HAND_OBJECT_COLOR, radii=POINT_RADIUS_M), static=True)
        _log_points(entity, cloud.reshape(-1, 3), np.full(len(cloud), cloud.shape[1]), indexes)


def log_tactile(data: dict[str, np.ndarray], rig: Rig, indexes: list[rr.TimeColumn]) -> None:
    """Tactile points (masked) coloured by |F| over the normal-force range, and each pad's force image."""
    if keys.TACTILE_POINTS in data and keys.TACTILE_POINTS_MASK in data:
        mask = np.asarray(data[keys.TACTILE_POINTS_MASK], dtype=bool)  # (T, 50)
        points = np.asarray(data[keys.TACTILE_POINTS])[mask]
        magnitude = (
            np.linalg.norm(np.asarray(data[keys.TACTILE_POINT_FORCES])[mask], axis=-1)
            if keys.TACTILE_POINT_FORCES in data
            else np.zeros(len(points))
        )
        entity = f"{WORLD}/{keys.TACTILE_POINTS}"
        rr.log(entity, rr.Points3D.from_fields(radii=TACTILE_RADIUS_M), static=True)
        high = float(rig.tactile.force_ranges[2, 1])  # the normal-force range's top, 25 N
        _log_points(entity, points, mask.sum(axis=1), indexes, scalar_colors(magnitude, 0.0, high, "inferno"))
    if keys.FORCE_IMAGE in data:
        rgb = force_image_colors(
            data[keys.FORCE_IMAGE], float(rig.tactile.force_ranges[2, 1])
        )  # (T, 22, 30, 3)
        for pad in rig.tactile.pads:
            pixels = rgb[
                :, pad.image_row : pad.image_row + pad.rows, pad.image_col : pad.image_col + pad.cols
            ]
            log_image_columns(f"{TACTILE_ROOT}/{pad.name}", pixels, indexes)


def log_episode_series(data: dict[str, np.ndarray], rig: Rig, indexes: list[rr.TimeColumn]) -> None:
    """Joint positions, state and the recorded actions as series."""
    if keys.JOINT_POSITIONS in data:
        log_joint_series(keys.JOINT_POSITIONS, rig.joint_names, data[keys.JOINT_POSITIONS], indexes)
    if keys.STATE in data:
        log_series(
            f"{SERIES}/{keys.STATE}", EE_POSE_NAMES + rig.hand_action_joints, data[keys.STATE], indexes
        )
    log_action_series(data.get(keys.ARM_ACTION), data.get(keys.HAND_ACTION), rig.hand_action_joints, indexes)


def log_policy(policy: Any, data: dict[str, np.ndarray], rig: Rig, indexes: list[rr.TimeColumn]) -> None:
    """Step ``policy`` through the episode; log each chunk's future EE positions and the predicted series."""
    observation_keys = sorted(key for key in data if key not in ACTION_KEYS)
    num_frames = len(indexes[0].times)
    frame_numbers = np.asarray(indexes[0].times)
    session_times = np.asarray(indexes[1].times) if len(indexes) > 1 else None
    predicted_arm = np.full((num_frames, 6), np.nan)
    predicted_hand = np.full((num_frames, len(rig.hand_action_joints)), np.nan)
    policy_entity, recorded_entity = (
        f"{WORLD}/policy/{keys.ARM_ACTION}",
        f"{WORLD}/recorded/{keys.ARM_ACTION}",
    )
    for entity, color in ((policy_entity, POLICY_COLOR), (recorded_entity, RECORDED_COLOR)):
        rr.log(entity, rr.LineStrips3D.from_fields(colors=color, radii=0.002), static=True)
    chunks = 0
    policy.reset()
    for t in range(num_frames):
        chunk = policy.step({key: data[key][t] for key in observation_keys})
        if chunk is None:
            continue
        stop = min(num_frames, t + len(chunk.arm_action))
        predicted_arm[t:stop] = chunk.arm_action[: stop - t]
        predicted_hand[t:stop] = chunk.hand_action[: stop - t]
        set_time(int(frame_numbers[t]), None if session_times is None else float(session_times[t]))
        rr.log(policy_entity, rr.LineStrips3D([chunk.arm_action[:, :3]]))
        if keys.ARM_ACTION in data:
            rr.log(recorded_entity, rr.LineStrips3D([data[keys.ARM_ACTION][t:stop, :3]]))
        chunks += 1
    log_action_series(predicted_arm, predicted_hand, rig.hand_action_joints, indexes, prefix="policy/")
    logger.info("policy: %d chunks over %d frames", chunks, num_frames)
