"""One frame's observation from a rig's live readings, built with conversion's own code (``observations``).

The policy server builds a raw-camera frame with it and the closed-loop evaluation builds the simulated
rig's frames with it, so a policy sees what ``transdex convert`` would have written for the same readings:
the clouds of every camera in the base frame (with the wrist camera's ICP correction carried from frame to
frame), the tactile points, the force image and the state.

Example::

    live = LiveObservations(rig, robot, convert_config)
    link_poses, taxel_positions = live.kinematics(q)                  # q: (23,) joint positions, rad
    frame = live.frame(q, link_poses, taxel_positions, forces, images) # images: one CameraFrame per camera
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from formats.rig import Rig
from transdex import keys
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.observations import CameraFrame, ObservationBuilder, force_images, states
from transdex.robot.assembly import RobotModel


class LiveObservations:
    """Frames of one stream of readings in time order; ``reset`` starts a new one from the calibration."""

    def __init__(self, rig: Rig, robot: RobotModel, config: ConvertConfig):
        self.rig, self.robot, self.config = rig, robot, config
        self.reset()

    def reset(self) -> None:
        self.builder = ObservationBuilder(self.rig, self.robot, self.config)

    def kinematics(
        self, joint_positions: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Link poses (L, 4, 4) and taxel positions (taxels, 3), base frame, of joint positions (23,)."""
        link_poses = self.robot.link_poses(joint_positions[None])
        taxel_positions, _ = self.robot.taxel_model.taxels(link_poses)
        return link_poses[0], taxel_positions[0]

    def frame(
        self,
        joint_positions: npt.NDArray[np.float64],
        link_poses: npt.NDArray[np.float64],
        taxel_positions: npt.NDArray[np.float64],
        forces: npt.NDArray[np.float32],
        images: list[CameraFrame] | None,
    ) -> dict[str, np.ndarray]:
        """The frame's dataset keys; without ``images`` (a reader of no cloud) the clouds are left out."""
        rig, robot = self.rig, self.robot
        frame: dict[str, np.ndarray] = {}
        if images is not None:
            cloud = self.builder.clouds(images, link_poses, taxel_positions, forces)
            frame |= {
                keys.GLOBAL_CLOUD_ZARR: cloud.global_cloud,
                keys.HAND_OBJECT_CLOUD: cloud.hand_object_cloud,
                keys.HAND_OBJECT_CLOUD_VISION: cloud.hand_object_cloud_vision,
            }
            tactile = cloud.tactile_points, cloud.tactile_points_mask, cloud.tactile_point_forces
        else:
            tactile = self.builder.tactile_points(taxel_positions, forces)
        return frame | {
            keys.TACTILE_POINTS: tactile[0],
            keys.TACTILE_POINTS_MASK: tactile[1],
            keys.TACTILE_POINT_FORCES: tactile[2],
            keys.TACTILE_FORCES: forces,
            keys.TAXEL_POSITIONS: taxel_positions.astype(np.float32),
            keys.FORCE_IMAGE: force_images(rig, forces[None])[0],
            keys.STATE: states(rig, robot, joint_positions[None])[0],
        }
