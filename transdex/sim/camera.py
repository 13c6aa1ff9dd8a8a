"""Pinhole cameras rendered by pybullet's TinyRenderer in the OpenCV convention.

Camera frame: OpenCV optical frame (x right, y down, z forward, metres). Pixel convention: integer
pixel (u, v) is the centre of column u, row v, and the principal point (cx, cy) is in the same
convention (RealSense ``ppx``/``ppy``, OpenCV K), so the pixel at (cx, cy) looks along the optical
axis; this matches ``transdex.geometry.pointcloud``'s back-projection.

The OpenGL matrices pybullet wants are built from the intrinsics exactly, principal point offset
included; the depth buffer is turned into metric z-depth (along the optical axis, not along the ray).
TinyRenderer works in DIRECT mode and takes about 19 ms for a 640x480 frame (docs/sources.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet

from formats.camera import CameraIntrinsics
from formats.errors import ConfigError
from transdex.geometry.transforms import invert_pose

# OpenGL camera axes (x right, y up, z backward) expressed in the OpenCV optical frame.
_OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
# Render clip planes (m).
DEFAULT_NEAR_M = 0.05  # below the D435's 0.1 m minimum range, so nothing valid is clipped
DEFAULT_FAR_M = 4.0  # beyond its 3 m maximum range


def d435_depth(width: int = 640, height: int = 480) -> CameraIntrinsics:
    """A D435 depth stream: 87 x 58 degree field of view (Intel datasheet), centred principal point."""
    fx = 0.5 * width / np.tan(np.radians(87.0) / 2)
    fy = 0.5 * height / np.tan(np.radians(58.0) / 2)
    return CameraIntrinsics(width, height, float(fx), float(fy), (width - 1) / 2, (height - 1) / 2)


@dataclass(frozen=True)
class CameraRender:
    """One rendered frame.

    depth_m: (H, W) float32 z-depth along the optical axis in metres, 0 where nothing was hit.
    rgb: (H, W, 3) uint8.
    segmentation: (H, W) int32 pybullet body unique id of each pixel, -1 where nothing was hit.
    """

    depth_m: npt.NDArray[np.float32]
    rgb: npt.NDArray[np.uint8]
    segmentation: npt.NDArray[np.int32]


def view_matrix(base_from_camera: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(4, 4) OpenGL view matrix (world -> OpenGL camera) of an OpenCV camera pose in the world."""
    camera_from_base = invert_pose(np.asarray(base_from_camera, dtype=np.float64))
    return _OPENCV_FROM_OPENGL @ camera_from_base


def projection_matrix(
    intrinsics: CameraIntrinsics, near_m: float = DEFAULT_NEAR_M, far_m: float = DEFAULT_FAR_M
) -> npt.NDArray[np.float64]:
    """(4, 4) OpenGL projection matrix reproducing ``intrinsics`` exactly, clipping at ``near_m``, ``far_m``.

    TinyRenderer samples its framebuffer column u at x_ndc = 2 u / W - 1 and row j (counted from the
    bottom) at y_ndc = 2 j / H - 1, then flips rows, so image row v sits at y_ndc = 1 - 2 (v + 1) / H
    (measured: a sphere on the optical axis lands half a pixel off, in opposite directions in u and
    v, with the textbook pixel-edge mapping). With u = fx x / z + cx and v = fy y / z + cy,
    u = fx x / z + cx the third column carries the principal point offset; y is flipped because
    image rows grow downwards while NDC y grows upwards.
    """
    if not 0 < near_m < far_m:
        raise ConfigError("near_m", f"near {near_m} m, far {far_m} m, expected 0 < near < far")
    k = intrinsics
    near, far = near_m, far_m
    return np.array(
        [
            [2 * k.fx / k.width, 0.0, 1 - 2 * k.cx / k.width, 0.0],
            [0.0, 2 * k.fy / k.height, 2 * (k.cy + 1) / k.height - 1, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def depth_from_buffer(buffer: npt.ArrayLike, near_m: float, far_m: float) -> npt.NDArray[np.float32]:
    """Metric z-depth (m) from an OpenGL depth buffer in [0, 1]; the far plane (no hit) becomes 0."""
    d = np.asarray(buffer, dtype=np.float64)
    z = far_m * near_m / (far_m - (far_m - near_m) * d)
    return np.where(d >= 1.0 - 1e-7, 0.0, z).astype(np.float32)


def render_camera(
    client_id: int,
    intrinsics: CameraIntrinsics,
    base_from_camera: npt.ArrayLike,
    hidden_bodies: Sequence[int] = (),
    near_m: float = DEFAULT_NEAR_M,
    far_m: float = DEFAULT_FAR_M,
) -> CameraRender:
    """Render depth, colour and segmentation from a camera at ``base_from_camera`` (4, 4, OpenCV),
    clipping at ``near_m`` and ``far_m`` (m).

    ``hidden_bodies`` are left out of this frame (their visual alpha is set to 0, which TinyRenderer
    skips, then restored): render once with the glass and once hiding it to get the background depth
    that ``depth_model.corrupt_depth`` shows through transparent pixels.
    """
    saved = []
    for body in hidden_bodies:
        for shape in pybullet.getVisualShapeData(body, physicsClientId=client_id):
            saved.append((body, shape[1], shape[7]))
            pybullet.changeVisualShape(
                body, shape[1], rgbaColor=[*shape[7][:3], 0.0], physicsClientId=client_id
            )
    view = view_matrix(base_from_camera)
    projection = projection_matrix(intrinsics, near_m, far_m)
    # pybullet reads both matrices as flat column-major lists.
    _, _, rgba, depth_buffer, segmentation = pybullet.getCameraImage(
        intrinsics.width,
        intrinsics.height,
        viewMatrix=view.T.reshape(-1).tolist(),
        projectionMatrix=projection.T.reshape(-1).tolist(),
        renderer=pybullet.ER_TINY_RENDERER,
        physicsClientId=client_id,
    )
    for body, link, rgba_color in saved:
        pybullet.changeVisualShape(body, link, rgbaColor=list(rgba_color), physicsClientId=client_id)
    shape = (intrinsics.height, intrinsics.width)
    return CameraRender(
        depth_m=depth_from_buffer(np.reshape(depth_buffer, shape), near_m, far_m),
        rgb=np.ascontiguousarray(np.reshape(rgba, shape + (4,))[..., :3], dtype=np.uint8),
        segmentation=np.reshape(segmentation, shape).astype(np.int32),
    )


def look_at(
    eye: npt.ArrayLike, target: npt.ArrayLike, up: npt.ArrayLike = (0.0, 0.0, 1.0)
) -> npt.NDArray[np.float64]:
    """(4, 4) ``base_from_camera`` of an OpenCV camera at ``eye`` looking at ``target`` (m, world).

    Image up (-y) is as close to ``up`` as the viewing direction allows.
    """
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ConfigError("up", "parallel to the viewing direction, expected any other direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose
