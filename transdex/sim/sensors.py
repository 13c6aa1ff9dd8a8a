"""The rig's sensors read off a live scene: each D435's depth and colour, and every taxel's force.

The recorder writes what they read into a session's files; the closed-loop evaluation feeds it to a
policy. Both go through this one class, so a policy is evaluated through the sensor models its
demonstrations were recorded with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from formats.rig import CameraSpec
from transdex.sim.depth_model import D435NoiseConfig, TransparentCorruptionConfig, corrupt_depth, tint_glass
from transdex.sim.scene import RigScene
from transdex.sim.tactile_model import TactileNoiseConfig, taxel_forces


@dataclass(frozen=True)
class SensorConfig:
    """Noise models of the simulated sensors (docs/sim/sensors.md)."""

    tactile: TactileNoiseConfig = field(default_factory=TactileNoiseConfig)
    depth_noise: D435NoiseConfig = field(default_factory=D435NoiseConfig)
    corruption: TransparentCorruptionConfig = field(default_factory=TransparentCorruptionConfig)


class RigSensors:
    """The cameras and tactile pads of ``scene``'s rig; ``transparent`` bodies get the glass depth model.

    ``rng_tactile`` and ``rng_depth`` are consumed in call order, so one seed gives one set of readings.
    """

    def __init__(
        self,
        scene: RigScene,
        transparent: tuple[int, ...],
        config: SensorConfig,
        rng_tactile: np.random.Generator,
        rng_depth: np.random.Generator,
    ):
        self.scene = scene
        self.transparent = transparent
        self.config = config
        self.rng_tactile = rng_tactile
        self.rng_depth = rng_depth
        taxels = scene.model.taxel_model
        self._taxel_links = np.array(
            [scene.link_indices[scene.model.link_names[i]] for i in taxels.link_index]
        )
        self._pad_rotations = np.concatenate(
            [
                np.repeat(pad.link_from_pad.matrix()[None, :3, :3], pad.taxel_count, axis=0)
                for pad in scene.rig.tactile.pads
            ]
        )

    def tactile_forces(
        self,
        link_poses: npt.NDArray[np.float64] | None = None,
        taxel_positions: npt.NDArray[np.float64] | None = None,
    ) -> npt.NDArray[np.float32]:
        """Forces (taxels, 3) [Fx, Fy, Fz] N in each pad's frame, from the scene's contacts now.

        ``link_poses`` (links, 4, 4) and ``taxel_positions`` (taxels, 3), the robot model's now, when the
        caller has them (``TaxelModel.taxels`` of the same poses); computed here otherwise.
        """
        scene = self.scene
        taxels = scene.model.taxel_model
        if link_poses is None:
            link_poses = scene.model.link_poses(scene.joint_positions()[None])[0]
        positions = taxels.taxels(link_poses[None])[0][0] if taxel_positions is None else taxel_positions
        poses = link_poses[taxels.link_index]
        frames = np.einsum("nij,njk->nik", poses[:, :3, :3], self._pad_rotations)
        return taxel_forces(
            scene.contacts(), self._taxel_links, positions, frames, self.config.tactile, self.rng_tactile
        )

    def camera_frame(self, camera: CameraSpec) -> tuple[npt.NDArray[np.uint16], npt.NDArray[np.uint8]]:
        """One D435 frame: rendered depth with sensor noise and glass corruption (mm), colour with tinted glass."""
        scene, transparent = self.scene, self.transparent
        render = scene.render(camera)
        glass = (
            np.isin(render.segmentation, transparent)
            if transparent
            else np.zeros(render.segmentation.shape, bool)
        )
        background = scene.render(camera, hidden=transparent).depth_m if glass.any() else None
        depth_m = corrupt_depth(
            render.depth_m,
            glass,
            camera.intrinsics.fx,
            self.rng_depth,
            noise=self.config.depth_noise,
            corruption=self.config.corruption,
            background_depth_m=background,
        )
        depth_mm = np.clip(np.rint(depth_m / camera.depth_scale_m), 0, np.iinfo(np.uint16).max).astype(
            np.uint16
        )
        return depth_mm, tint_glass(render.rgb, glass)
