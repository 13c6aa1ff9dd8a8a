"""The served policy and its sessions: one robot's episodes, the freshness rule, frames from messages.

A session steps its own ``transdex.inference.Policy`` (its obs_T window, cached per-frame features and
sampling noise) over the one model the server loaded. In raw mode it also holds ``LiveObservations``, so
the wrist camera's ICP correction carries from frame to frame as in ``convert``.

Freshness: the newest frame wins. A frame whose timestamp is not newer than the last one answered, or
that a newer frame of the same session overtook while it waited, is dropped (counted, never stepped):
the window only ever holds frames in time order.
"""

from __future__ import annotations

import hashlib
import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formats.dataset_zarr import DatasetReader
from formats.errors import FormatError
from formats.rig import Rig, rig_from_document
from transdex import keys
from transdex.evaluation.closed_loop import dataset_conversion, trained_on
from transdex.inference import Policy, load_policy
from transdex.models.interface import PolicyModel
from transdex.pipeline.alignment import align_nearest
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.live import LiveObservations
from transdex.pipeline.observations import CameraFrame, shape_meta
from transdex.policy_api import ActionChunk
from transdex.robot.assembly import RobotModel
from transdex.serving import transdex_serve_pb2 as pb
from transdex.serving.wire import WireError, from_tensor, to_tensor
from transdex.sim.privileged import OBJECT_POSE_DIM, OBJECT_SHAPE_DIM

Spec = tuple[tuple[int, ...], str]  # (shape, dtype) of one frame's array
RECALIBRATED = frozenset({"name", "cameras"})  # what a session's rig may change of the policy's
# Joints are read past their limits under contact (the simulated hand's pinky by 0.53 rad while pouring);
# half a turn past, a reading is no joint position (degrees sent as radians, another joint order).
JOINT_MARGIN_RAD = math.pi


@dataclass(frozen=True)
class ServedPolicy:
    """What the server loads once: the model, the rig and conversion settings of the dataset it learnt."""

    name: str
    model: PolicyModel
    device: str
    rig: Rig
    robot: RobotModel
    convert: ConvertConfig
    observation: dict[str, Spec]  # the policy's observation keys, sorted
    sha256: str  # of the policy.pt served; empty for a model built in memory

    @classmethod
    def load(
        cls,
        checkpoint: str | Path,
        dataset: str | Path | None = None,
        device: str = "cpu",
        precision: str = "fp32",
    ) -> ServedPolicy:
        """``dataset``: for the rig and conversion settings; default: the one the checkpoint was trained on.
        ``precision``: fp32, or int8 (``transdex.models.quantize``)."""
        checkpoint = Path(checkpoint)
        name, model = load_policy(checkpoint, device, precision)
        reader = DatasetReader.open(dataset if dataset is not None else trained_on(checkpoint))
        sha256 = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
        return cls.of(name, model, reader.rig(), dataset_conversion(reader), device, sha256)

    @classmethod
    def of(
        cls,
        name: str,
        model: PolicyModel,
        rig: Rig,
        convert: ConvertConfig,
        device: str = "cpu",
        sha256: str = "",
    ) -> ServedPolicy:
        """A model (in eval mode, on ``device``) served for ``rig`` frames converted with ``convert``."""
        specs = shape_meta(rig, convert) | {
            keys.OBJECT_POSE: ((OBJECT_POSE_DIM,), "float32"),
            keys.OBJECT_SHAPE: ((OBJECT_SHAPE_DIM,), "float32"),
        }
        observation = {key: specs[key] for key in model.config.observation_keys}
        return cls(name, model, device, rig, RobotModel.from_rig(rig), convert, observation, sha256)

    def max_skew_s(self, rate_hz: float) -> float:
        """How far a stream's sample may be from the frame's time: convert's gap rule for its rate."""
        return self.convert.max_gap_periods / rate_hz

    def session_rig(self, rig_json: str) -> Rig:
        """The rig a session's raw frames come from: the policy's, or one with its cameras recalibrated."""
        if not rig_json:
            return self.rig
        try:
            document = json.loads(rig_json)
        except json.JSONDecodeError as error:
            raise WireError(f"rig_json: not JSON ({error.msg} at character {error.pos})") from None
        if not isinstance(document, dict):
            raise WireError("rig_json: not a rig profile document (a JSON object)")
        differs = sorted(
            key
            for key in set(document) | set(self.rig.document)
            if key not in RECALIBRATED and document.get(key) != self.rig.document.get(key)
        )
        if differs:
            raise WireError(
                f"rig_json: {', '.join(differs)} differ from the policy's rig (only cameras may change)"
            )
        try:  # relative references resolve as the policy's rig's
            return rig_from_document(document, self.rig.source_path)
        except FormatError as error:
            raise WireError(f"rig_json: {error}") from None

    def open_reply(self, session_id: str, action_steps: int, rig: Rig) -> pb.OpenReply:
        config = self.model.config
        return pb.OpenReply(
            session_id=session_id,
            policy=self.name,
            checkpoint_sha256=self.sha256,
            obs_t=config.obs_T,
            pred_t=config.pred_T,
            action_steps=action_steps,
            fps=self.convert.fps,
            observation=[
                pb.ArraySpec(key=key, dtype=dtype, shape=shape)
                for key, (shape, dtype) in self.observation.items()
            ],
            cameras=[
                pb.CameraInfo(
                    name=c.name,
                    width=c.intrinsics.width,
                    height=c.intrinsics.height,
                    depth_scale_m=c.depth_scale_m,
                    max_skew_s=self.max_skew_s(c.rate_hz),
                )
                for c in rig.cameras
            ],
            joints=len(rig.joint_names),
            taxels=rig.tactile.taxel_count,
            joints_max_skew_s=self.max_skew_s(rig.robot_rate_hz),
            taxels_max_skew_s=self.max_skew_s(rig.tactile_rate_hz),
            hand_joints=len(rig.hand_action_joints),
        )


@dataclass(frozen=True)
class RawReadings:
    """A raw frame's arrays, checked against the rig."""

    joint_positions: np.ndarray  # (23,) float64
    taxel_forces: np.ndarray  # (taxels, 3) float32
    images: list[CameraFrame]  # one per rig camera, the rig's order


@dataclass(frozen=True)
class StepResult:
    dropped: bool
    chunk: ActionChunk | None


class Session:
    """One client's episodes. ``step`` calls of a session are serialised; sessions run in parallel."""

    def __init__(
        self, served: ServedPolicy, raw: bool, seed: int, action_steps: int | None, rig_json: str = ""
    ):
        self.served = served
        self.raw = raw
        if rig_json and not raw:
            raise WireError("rig_json: only for MODE_RAW (observation frames are built by the client)")
        self.rig = served.session_rig(rig_json)
        try:
            self.policy = Policy(served.model, served.device, seed=seed, action_steps=action_steps)
        except ValueError as error:
            raise WireError(str(error)) from None
        if raw and keys.OBJECT_POSE in served.observation:
            raise WireError(
                f"mode: {served.name} reads {keys.OBJECT_POSE}, which no camera gives: observation mode"
            )
        # The robot model is the policy's: a session rig has the same arm, hand and taxels.
        self.live = LiveObservations(self.rig, served.robot, served.convert) if raw else None
        self.frames = self.dropped = 0
        self.touched = time.monotonic()  # the last call; the server frees a session idle for too long
        self._lock = threading.Lock()  # one step at a time, in order
        self._newest_lock = threading.Lock()
        self._answered_t = self._newest_t = -math.inf

    def reset(self, seed: int) -> None:
        """A new episode: empty window, noise from ``seed``, ICP from the calibration, freshness restarted."""
        with self._lock, self._newest_lock:
            self.policy.seed = seed
            self.policy.reset()
            if self.live is not None:
                self.live.reset()
            self._answered_t = self._newest_t = -math.inf

    def step(self, timestamp_s: float, frame: Callable[[], dict[str, np.ndarray]]) -> StepResult:
        """Step the policy on the frame ``frame()`` builds, unless it is stale (then dropped, counted)."""
        with self._newest_lock:
            self._newest_t = max(self._newest_t, timestamp_s)
        with self._lock:
            if timestamp_s <= self._answered_t or timestamp_s < self._newest_t:
                self.dropped += 1
                return StepResult(dropped=True, chunk=None)
            chunk = self.policy.step(frame())
            self._answered_t = timestamp_s
            self.frames += 1
            return StepResult(dropped=False, chunk=chunk)

    def observation(self, message: pb.Observation) -> dict[str, np.ndarray]:
        """The policy's frame of an observation-mode message: exactly its keys, shapes and dtypes."""
        specs = self.served.observation
        extra = sorted(set(message.arrays) - set(specs))
        missing = sorted(set(specs) - set(message.arrays))
        if extra or missing:
            raise WireError(f"observation: keys missing {missing}, unexpected {extra}")
        return {
            key: from_tensor(message.arrays[key], f"observation.{key}", dtype, shape)
            for key, (shape, dtype) in specs.items()
        }

    def readings(self, message: pb.RawFrame, timestamp_s: float) -> RawReadings:
        """A raw frame's arrays, each stream within convert's gap tolerance of the frame's time."""
        rig = self.rig
        self._check_time(
            "raw.joint_positions", message.joint_positions_timestamp_s, timestamp_s, rig.robot_rate_hz
        )
        self._check_time(
            "raw.taxel_forces", message.taxel_forces_timestamp_s, timestamp_s, rig.tactile_rate_hz
        )
        images = {image.name: image for image in message.cameras}
        names = [c.name for c in rig.cameras]
        if sorted(images) != sorted(names) or len(images) != len(message.cameras):
            raise WireError(
                f"raw.cameras: {[i.name for i in message.cameras]}, expected one image each of {names}"
            )
        frames = []
        for camera in rig.cameras:
            image, field = images[camera.name], f"raw.cameras[{camera.name}]"
            self._check_time(field, image.timestamp_s, timestamp_s, camera.rate_hz)
            if not math.isclose(image.depth_scale_m, camera.depth_scale_m, rel_tol=1e-9):
                raise WireError(
                    f"{field}.depth_scale_m: {image.depth_scale_m}, expected {camera.depth_scale_m}"
                )
            size = (camera.intrinsics.height, camera.intrinsics.width)
            depth = from_tensor(image.depth, f"{field}.depth", "uint16", size)
            color = (
                from_tensor(image.color, f"{field}.color", "uint8", (*size, 3))
                if image.HasField("color")
                else np.zeros((*size, 3), np.uint8)  # no colour: black points, as a depth-only camera
            )
            frames.append(CameraFrame(camera.name, depth, color))
        return RawReadings(
            joint_positions=self._within_limits(
                from_tensor(
                    message.joint_positions, "raw.joint_positions", "float64", (len(rig.joint_names),)
                )
            ),
            taxel_forces=from_tensor(
                message.taxel_forces, "raw.taxel_forces", "float32", (rig.tactile.taxel_count, 3)
            ),
            images=frames,
        )

    def raw_frame(self, readings: RawReadings) -> dict[str, np.ndarray]:
        """The policy's frame built from raw readings by conversion's code (call in time order: ICP state)."""
        assert self.live is not None
        q = readings.joint_positions
        link_poses, taxel_positions = self.live.kinematics(q)
        frame = self.live.frame(q, link_poses, taxel_positions, readings.taxel_forces, readings.images)
        return {key: frame[key] for key in self.served.observation}

    def _within_limits(self, q: np.ndarray) -> np.ndarray:
        """Joint positions a robot can be at: inside the rig's limits, give or take JOINT_MARGIN_RAD."""
        rig = self.rig
        outside = np.flatnonzero(
            (q < rig.joint_lower - JOINT_MARGIN_RAD) | (q > rig.joint_upper + JOINT_MARGIN_RAD)
        )
        if outside.size:
            i = int(outside[0])
            raise WireError(
                f"raw.joint_positions: {rig.joint_names[i]} at {q[i]:g} rad, outside its limits "
                f"[{rig.joint_lower[i]:g}, {rig.joint_upper[i]:g}]"
            )
        return q

    def _check_time(self, field: str, stream_t: float, frame_t: float, rate_hz: float) -> None:
        gap = self.served.max_skew_s(rate_hz)
        if (
            not math.isfinite(stream_t)
            or not align_nearest([stream_t], [frame_t], gap, stream=field).valid[0]
        ):
            raise WireError(f"{field}: timestamp {stream_t} is over {gap:g} s from the frame's {frame_t}")


def chunk_message(chunk: ActionChunk, timestamp_s: float, fps: float) -> pb.Chunk:
    """Action i of a chunk is the target to reach at the frame's time + (i + 1) / fps (the dataset's rule)."""
    steps = np.arange(1, len(chunk.action) + 1)
    return pb.Chunk(
        arm_action=to_tensor(chunk.arm_action, "float32"),
        hand_action=to_tensor(chunk.hand_action, "float32"),
        frame_index=chunk.frame_index,
        observation_timestamp_s=timestamp_s,
        action_timestamps_s=(timestamp_s + steps / fps).tolist(),
    )
