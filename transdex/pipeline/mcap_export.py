"""One MCAP per session: what conversion computed, on the session's wall-clock time line.

Topics are ``/`` + the names in ``transdex.keys`` (docs/formats/mcap.md): clouds as foxglove.PointCloud
in the ``base`` frame, camera images as RawImage with their CameraCalibration, the robot's links and
the cameras as FrameTransforms from forward kinematics, and typed JSON channels (schemas/) for joint
states, commands, glove, mocap and the force image.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import numpy.typing as npt

from formats.mcap_session import TF_TOPIC, SessionMcapWriter
from formats.rig import Rig
from formats.schema import load_schema
from transdex import keys
from transdex.geometry.transforms import quat_from_matrix
from transdex.pipeline.observations import CameraFrame, CloudFrame

BASE_FRAME = "base"


def start_time_ns(start_time: str) -> int:
    """Nanoseconds since the Unix epoch of the manifest's ISO 8601 ``start_time``."""
    moment = dt.datetime.fromisoformat(start_time.replace("Z", "+00:00"))
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=dt.timezone.utc)
    delta = moment - dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)
    return (delta.days * 86_400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1_000


class McapExport:
    """Writes the converted frames of one session through a SessionMcapWriter."""

    def __init__(self, writer: SessionMcapWriter, rig: Rig, link_names: tuple[str, ...], start_ns: int):
        self.writer = writer
        self.rig = rig
        self.link_names = link_names
        self.start_ns = start_ns
        self._schemas = {name: load_schema(name) for name in ("joint_states", "commands", "glove", "mocap")}

    def write_frame(
        self,
        t_s: float,
        link_poses: npt.NDArray[np.float64],
        images: list[CameraFrame],
        clouds: CloudFrame,
        force_image: npt.NDArray[np.float32],
        row: dict[str, npt.NDArray],
    ) -> None:
        """All messages of one dataset frame at session time ``t_s``; ``row`` holds the frame's
        dataset values (state, actions, joints, glove, mocap)."""
        w, t = self.writer, self.start_ns + int(round(t_s * 1e9))
        cameras = sorted(clouds.camera_poses)
        poses = np.array([*link_poses, *(clouds.camera_poses[name] for name in cameras)])
        names = [*self.link_names, *(f"camera_{name}" for name in cameras)]
        # One batched conversion: per matrix it cost 0.5 ms, 1.5 s of a 12 s session's conversion.
        quats = quat_from_matrix(poses)
        transforms = [(BASE_FRAME, name, pose[:3, 3], q) for name, pose, q in zip(names, poses, quats)]
        w.write_frame_transforms(TF_TOPIC, t, transforms)
        for image in images:
            camera = next(c for c in self.rig.cameras if c.name == image.name)
            frame_id = f"camera_{image.name}"
            base = f"/camera/{image.name}"
            k = camera.intrinsics
            w.write_camera_calibration(
                f"{base}/calibration", t, frame_id, k.width, k.height, k.matrix, np.zeros(5)
            )
            w.write_raw_image(f"{base}/depth", t, frame_id, image.depth_mm, "16UC1")
            w.write_raw_image(f"{base}/color", t, frame_id, image.color, "rgb8")
        cloud = clouds.global_cloud
        w.write_point_cloud(
            f"/{keys.GLOBAL_CLOUD}",
            t,
            BASE_FRAME,
            np.ascontiguousarray(cloud[:, :3]),
            rgb=(cloud[:, 3:] * 255.0 + 0.5).astype(np.uint8),
        )
        w.write_point_cloud(f"/{keys.HAND_OBJECT_CLOUD}", t, BASE_FRAME, clouds.hand_object_cloud)
        mask = clouds.tactile_points_mask
        forces = clouds.tactile_point_forces[mask]
        w.write_point_cloud(
            f"/{keys.TACTILE_POINTS}",
            t,
            BASE_FRAME,
            clouds.tactile_points[mask],
            scalars={
                "fx": forces[:, 0],
                "fy": forces[:, 1],
                "fz": forces[:, 2],
                "force_magnitude": np.linalg.norm(forces, axis=1).astype(np.float32),
            },
        )
        w.write_force_image(f"/{keys.FORCE_IMAGE}", t, "palm", force_image)
        w.write_json(
            "/joint_states",
            t,
            "transdex.JointStates",
            self._schemas["joint_states"],
            {
                "names": list(self.rig.joint_names),
                "positions_rad": row[keys.JOINT_POSITIONS].tolist(),
                "ee_pose6": row[keys.STATE][:6].tolist(),
            },
        )
        w.write_json(
            "/commands",
            t,
            "transdex.Commands",
            self._schemas["commands"],
            {
                "arm_action": row[keys.ARM_ACTION].tolist(),
                "hand_action": row[keys.HAND_ACTION].tolist(),
                "hand_joint_names": list(self.rig.hand_action_joints),
            },
        )
        if row[keys.GLOVE_VALID]:
            w.write_json(
                f"/{keys.GLOVE}",
                t,
                "transdex.Glove",
                self._schemas["glove"],
                {
                    "channels": list(self.rig.glove.channels),
                    "angles_deg": row[keys.GLOVE].tolist(),
                },
            )
        if row[keys.MOCAP_VALID]:
            w.write_json(
                f"/{keys.MOCAP}",
                t,
                "transdex.Mocap",
                self._schemas["mocap"],
                {
                    "rigid_body": self.rig.mocap.rigid_body,
                    "position_m": row[keys.MOCAP][:3].tolist(),
                    "quat_xyzw": row[keys.MOCAP][3:].tolist(),
                },
            )
