"""The object part of a sample from a rendered, corrupted depth view instead of surface sampling.

For the sim-to-real variants (paper, "Pre-training Dataset": the noisy object cloud; ``--depth-view``)
the posed hand and glass are rendered by pybullet's TinyRenderer from a random viewpoint around the
glass, the depth on glass pixels goes through the simulation's D435 model
(``transdex.sim.depth_model.corrupt_depth``: holes, background seen through the glass, lost
silhouette, axial noise), is quantised to the D435's 1 mm units and back-projected; the pixels the
glass covers become the object points. The hand in front of the glass occludes it, as on the rig.

The camera is a window of a 640 x 480 D435 depth stream (its focal length and pixel size) centred on
the glass: the glass covers the same pixels as in the full frame, at an eighth of the pixels to render.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from formats.camera import CameraIntrinsics
from formats.errors import ConfigError
from transdex.corpus.noise import refill
from transdex.geometry.pointcloud import DepthBackprojector
from transdex.geometry.transforms import transform_points
from transdex.sim.camera import d435_depth, look_at, render_camera
from transdex.sim.depth_model import TransparentCorruptionConfig, corrupt_depth

FloatArray = npt.NDArray[np.float64]

# The full frame whose pixels the window keeps: corrupt_depth's pixel sizes are given for it.
FULL_WIDTH_PX = 640
FULL_HEIGHT_PX = 480
DEPTH_UNIT_M = 0.001  # D435 depth unit


@dataclass(frozen=True)
class DepthViewConfig:
    """Whether and how the object points come from a rendered depth view."""

    enabled: bool = False  # --depth-view
    window_px: int = 192  # square window of the 640 x 480 frame: a 15 cm glass spans 90 px at 0.55 m
    min_object_pixels: int = 32  # a view that sees fewer glass points is drawn again ...
    max_views: int = 8  # ... up to this many times
    corruption: TransparentCorruptionConfig = TransparentCorruptionConfig()

    def __post_init__(self) -> None:
        if not 16 <= self.window_px <= FULL_HEIGHT_PX:
            raise ConfigError("depth_view.window_px", f"{self.window_px}, expected 16..{FULL_HEIGHT_PX}")
        if self.min_object_pixels < 1 or self.max_views < 1:
            raise ConfigError("depth_view.min_object_pixels", "min_object_pixels and max_views must be >= 1")


class DepthViewer:
    """Renders depth views of a glass in a grasp; holds the window's intrinsics and ray grid."""

    def __init__(self, config: DepthViewConfig):
        self.config = config
        full = d435_depth(FULL_WIDTH_PX, FULL_HEIGHT_PX)
        size = config.window_px
        self.intrinsics = CameraIntrinsics(size, size, full.fx, full.fy, (size - 1) / 2, (size - 1) / 2)
        self.backproject = DepthBackprojector.from_intrinsics(self.intrinsics)
        # corrupt_depth scales its pixel sizes by width / 640; undo that for a window of the full frame.
        scale = FULL_WIDTH_PX / size
        c = config.corruption
        self.corruption = replace(
            c,
            blob_sigma_px=c.blob_sigma_px * scale,
            edge_width_px=c.edge_width_px * scale,
            refraction_shift_px=c.refraction_shift_px * scale,
        )

    def object_points(
        self,
        client: int,
        glass_body: int,
        centre: FloatArray,
        count: int,
        distance_m: tuple[float, float],
        jitter_m: float,
        rng: np.random.Generator,
    ) -> FloatArray:
        """``count`` object points (count, 3) m, palm (world) frame, seen by a corrupted depth view.

        The camera looks at ``centre`` (3,) from a distance drawn in ``distance_m``, from the side of
        the glass away from the palm (the world origin), where a wrist or table camera sees it. The
        visible points are subsampled, or refilled with jittered copies, to exactly ``count``.
        """
        k = self.intrinsics
        for _ in range(self.config.max_views):
            direction = rng.standard_normal(3)
            direction /= max(float(np.linalg.norm(direction)), 1e-12)
            if direction @ centre < 0:
                direction = -direction
            up = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
            palm_from_camera = look_at(centre + direction * rng.uniform(*distance_m), centre, up)
            render = render_camera(client, k, palm_from_camera)
            glass = render.segmentation == glass_body
            if glass.sum() < self.config.min_object_pixels:
                continue
            background = render_camera(client, k, palm_from_camera, hidden_bodies=[glass_body])
            depth_m = corrupt_depth(
                render.depth_m,
                glass,
                k.fx,
                rng,
                corruption=self.corruption,
                background_depth_m=background.depth_m,
            )
            depth_mm = np.rint(depth_m / DEPTH_UNIT_M).astype(np.uint16)
            points, pixels = self.backproject(depth_mm, DEPTH_UNIT_M)
            points = points[glass.reshape(-1)[pixels]]
            if len(points) >= self.config.min_object_pixels:
                points = transform_points(palm_from_camera, points.astype(np.float64))
                if len(points) >= count:
                    return points[rng.choice(len(points), size=count, replace=False)]
                return refill(points, count, jitter_m, rng)
        raise ConfigError(
            "depth_view.max_views",
            f"no view of {self.config.max_views} saw "
            f"{self.config.min_object_pixels} glass points, expected a visible glass",
        )
