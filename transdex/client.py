"""The client of ``transdex serve``: a policy stepped over gRPC, with ``inference.Policy``'s interface.

Three lines in a control loop::

    policy = RemotePolicy("127.0.0.1:50051")          # opens a session (observation mode)
    chunk = policy.step(frame)                         # the frame Policy.step takes; a chunk when one is due
    policy.close()

Raw-camera mode sends the sensors' readings and the server builds the observation as ``convert`` does::

    policy = RemotePolicy("127.0.0.1:50051", raw=True)
    chunk = policy.step_raw(t, {"table": CameraReading(depth, 0.001, t_depth, color), ...}, q, t_q, forces, t_f)

Each chunk carries the timestamp of the frame it came from and the time each action is meant for, so the
robot side can skip stale actions. This module imports grpc and numpy, not torch: a robot's control stack
needs nothing else of TransDex. A call that fails raises ``ServerError`` with the server's one line.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import grpc
import numpy as np
import numpy.typing as npt

from formats.errors import TransDexError
from formats.rig import read_rig
from transdex.policy_api import ActionChunk
from transdex.serving import transdex_serve_pb2 as pb
from transdex.serving import transdex_serve_pb2_grpc as pb_grpc
from transdex.serving.wire import WireError, from_tensor, to_tensor

TOKEN_METADATA = "authorization"  # as the server's


class ServerError(TransDexError):
    """A call the server refused or could not complete: ``<address>: <status>: <its one line>``."""


@dataclass
class ServedChunk(ActionChunk):
    observation_timestamp_s: float  # the timestamp of the frame it was computed from
    action_timestamps_s: npt.NDArray[np.float64]  # (pred_T,) action i is the target to reach at this time


@dataclass(frozen=True)
class CameraReading:
    """One camera's images of a raw frame."""

    depth: npt.NDArray[np.uint16]  # (H, W) depth units
    depth_scale_m: float  # metres per depth unit
    timestamp_s: float  # device timestamp
    color: npt.NDArray[np.uint8] | None = None  # (H, W, 3)


class RemotePolicy:
    """One session of a policy server. ``seed`` and ``action_steps`` as ``inference.Policy``'s."""

    def __init__(
        self,
        address: str = "127.0.0.1:50051",
        seed: int = 0,
        action_steps: int | None = None,
        raw: bool = False,
        token: str | None = None,
        timeout_s: float = 10.0,
        max_message_bytes: int = 16 * 2**20,
        expect_checkpoint: str | Path | None = None,
        rig: str | Path | None = None,
    ):
        """``expect_checkpoint``: a policy.pt the server must be serving (compared by sha256), or ServerError.
        ``rig`` (raw mode): this robot's rig profile, when its cameras were calibrated again since the
        policy's dataset was recorded (read and validated here; the server checks the rest is the same)."""
        self.address, self.seed, self.raw, self.timeout_s = address, seed, raw, timeout_s
        self.metadata = ((TOKEN_METADATA, f"Bearer {token}"),) if token else ()
        self.channel = grpc.insecure_channel(
            address,
            options=[
                ("grpc.max_send_message_length", max_message_bytes),
                ("grpc.max_receive_message_length", max_message_bytes),
            ],
        )
        self.stub = pb_grpc.PolicyServerStub(self.channel)
        mode = pb.MODE_RAW if raw else pb.MODE_OBSERVATION
        rig_json = "" if rig is None else json.dumps(read_rig(rig).document)
        try:  # no waiting for a server that is not there: a control loop wants to know now
            self.info: pb.OpenReply = self._call(
                self.stub.Open,
                pb.OpenRequest(mode=mode, seed=seed, action_steps=action_steps or 0, rig_json=rig_json),
            )
        except ServerError:
            self.channel.close()
            raise
        self.session_id = self.info.session_id
        expected = None if expect_checkpoint is None else hashlib.sha256(Path(expect_checkpoint).read_bytes())
        if expected is not None and expected.hexdigest() != self.info.checkpoint_sha256:
            self.close()
            raise ServerError(f"{address}: serves another policy than {expect_checkpoint}")
        self.action_steps, self.obs_T, self.pred_T = self.info.action_steps, self.info.obs_t, self.info.pred_t
        self.observation = {s.key: (tuple(s.shape), s.dtype) for s in self.info.observation}
        self.dropped_frames = 0

    def reset(self) -> None:
        """Start a new episode: empty window, sampling noise restarted from ``self.seed``."""
        self._call(self.stub.Reset, pb.ResetRequest(session_id=self.session_id, seed=self.seed))

    def step(self, frame: Mapping[str, np.ndarray], timestamp_s: float | None = None) -> ServedChunk | None:
        """Observation mode: one frame of the policy's keys (no time axis), as ``Policy.step`` takes it.

        ``timestamp_s``: the frame's time (default: now, on this machine's monotonic clock)."""
        missing = sorted(set(self.observation) - set(frame))
        if missing:
            raise WireError(f"observation: the frame lacks {', '.join(missing)}")
        arrays = {key: to_tensor(frame[key], dtype) for key, (_, dtype) in self.observation.items()}
        return self._step(pb.StepRequest(observation=pb.Observation(arrays=arrays)), timestamp_s)

    def step_raw(
        self,
        timestamp_s: float,
        cameras: Mapping[str, CameraReading],
        joint_positions: npt.ArrayLike,
        joint_positions_timestamp_s: float,
        taxel_forces: npt.ArrayLike,
        taxel_forces_timestamp_s: float,
    ) -> ServedChunk | None:
        """Raw mode: every camera's images, the joint positions (23,) rad and taxel forces (660, 3) N."""
        images = [
            pb.CameraImage(
                name=name,
                timestamp_s=reading.timestamp_s,
                depth=to_tensor(reading.depth, "uint16"),
                depth_scale_m=reading.depth_scale_m,
                color=None if reading.color is None else to_tensor(reading.color, "uint8"),
            )
            for name, reading in cameras.items()
        ]
        raw = pb.RawFrame(
            cameras=images,
            joint_positions_timestamp_s=joint_positions_timestamp_s,
            joint_positions=to_tensor(joint_positions, "float64"),
            taxel_forces_timestamp_s=taxel_forces_timestamp_s,
            taxel_forces=to_tensor(taxel_forces, "float32"),
        )
        return self._step(pb.StepRequest(raw=raw), timestamp_s)

    def close(self) -> None:
        """End the session (the server would free it after its timeout anyway) and the connection."""
        try:
            self._call(self.stub.Close, pb.CloseRequest(session_id=self.session_id))
        finally:
            self.channel.close()

    def __enter__(self) -> RemotePolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _step(self, request: pb.StepRequest, timestamp_s: float | None) -> ServedChunk | None:
        request.session_id = self.session_id
        request.timestamp_s = time.monotonic() if timestamp_s is None else timestamp_s
        reply: pb.StepReply = self._call(self.stub.Step, request)
        self.dropped_frames = reply.dropped_frames
        if not reply.HasField("chunk"):
            return None
        chunk, pred_T = reply.chunk, self.pred_T
        arm = from_tensor(chunk.arm_action, "chunk.arm_action", "float32", (pred_T, 6))
        hand = from_tensor(chunk.hand_action, "chunk.hand_action", "float32", (pred_T, self.info.hand_joints))
        return ServedChunk(
            arm_action=arm,
            hand_action=hand,
            action=np.concatenate([arm, hand], axis=1),
            frame_index=chunk.frame_index,
            observation_timestamp_s=chunk.observation_timestamp_s,
            action_timestamps_s=np.array(chunk.action_timestamps_s, dtype=np.float64),
        )

    def _call(self, method: grpc.UnaryUnaryMultiCallable, request: object) -> object:
        try:
            return method(request, timeout=self.timeout_s, metadata=self.metadata)
        except grpc.RpcError as error:
            raise ServerError(f"{self.address}: {error.code().name}: {error.details()}") from None
