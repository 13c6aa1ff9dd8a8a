"""Point clouds from depth images: back-projection, box crops, voxel downsampling.

Frames: back-projected points are in the camera optical frame (OpenCV: x right, y down, z forward,
metres). Pixel convention: integer pixel (u, v) is the centre of column u, row v, and the principal
point (cx, cy) is given in the same convention, as RealSense ``ppx``/``ppy`` and OpenCV's K are; so
the pixel at (cx, cy) back-projects onto the optical axis.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from formats.camera import CameraIntrinsics
from transdex.geometry.transforms import invert_pose, transform_points

# D435 minimum depth at 848x480 is about 0.2 m; below 0.1 m readings are noise (RealSense datasheet).
DEFAULT_MIN_DEPTH_M = 0.1
# Depth error grows as z^2 (3.6 mm at 1 m); a table-top rig needs nothing beyond 2 m.
DEFAULT_MAX_DEPTH_M = 2.0


class DepthBackprojector:
    """Back-projects depth images of one camera's intrinsics, holding that camera's ray grid.

    The ray grid ``((u - cx) / fx, (v - cy) / fy)`` of the strided pixels is computed once here, so
    a stream of frames pays only the multiply by depth. It takes the full image, or only the pixels it
    reads (``image[::stride, ::stride]``, ``strided_shape``), which is what convert sends its workers.
    """

    def __init__(self, fx: float, fy: float, cx: float, cy: float, width: int, height: int, stride: int = 1):
        """Args: focal lengths and principal point in pixels; image size in pixels; stride >= 1
        keeps every ``stride``-th row and column, starting at row 0 and column 0."""
        if stride < 1:
            raise ValueError(f"DepthBackprojector: stride={stride}, expected >= 1")
        if fx <= 0 or fy <= 0:
            raise ValueError(f"DepthBackprojector: fx={fx}, fy={fy}, expected > 0")
        self.width = width
        self.height = height
        self.stride = stride
        u = np.arange(0, width, stride)
        v = np.arange(0, height, stride)
        # (h', w') grids, flattened row-major like the strided image.
        self._ray_x = np.tile(((u - cx) / fx).astype(np.float32), v.size)
        self._ray_y = np.repeat(((v - cy) / fy).astype(np.float32), u.size)
        self._pixel_index = (v[:, None] * width + u[None, :]).reshape(-1).astype(np.int64)
        self.strided_shape = (v.size, u.size)
        self._strided_index = np.arange(v.size * u.size, dtype=np.int64)

    @classmethod
    def from_intrinsics(cls, k: CameraIntrinsics, stride: int = 1) -> DepthBackprojector:
        """The back-projector of a camera's pinhole intrinsics."""
        return cls(k.fx, k.fy, k.cx, k.cy, k.width, k.height, stride)

    def __call__(
        self,
        depth_mm: npt.NDArray[np.uint16],
        depth_scale_m: float = 0.001,
        *,
        min_depth_m: float = DEFAULT_MIN_DEPTH_M,
        max_depth_m: float = DEFAULT_MAX_DEPTH_M,
    ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
        """Points of the pixels with depth in [min_depth_m, max_depth_m]; 0 (no reading) is dropped.

        Args:
            depth_mm: (H, W) uint16 depth image in device units (mm on a D435), or its strided pixels
                (``strided_shape``).
            depth_scale_m: metres per depth unit (0.001 for a D435).

        Returns:
            points (M, 3) float32 in metres, camera optical frame, in row-major pixel order;
            pixel_indices (M,) int64 into the flattened image as given, so that
            ``rgb.reshape(-1, 3)[pixel_indices]`` gives each point's colour (``rgb`` as strided as the depth).
        """
        if depth_mm.shape == (self.height, self.width):
            raw, index = depth_mm[:: self.stride, :: self.stride].reshape(-1), self._pixel_index
        elif depth_mm.shape == self.strided_shape:
            raw, index = depth_mm.reshape(-1), self._strided_index
        else:
            raise ValueError(
                f"DepthBackprojector: depth shape {depth_mm.shape}, expected {(self.height, self.width)}"
                f" or its stride-{self.stride} pixels {self.strided_shape}"
            )
        z = raw.astype(np.float32) * np.float32(depth_scale_m)
        keep = (raw > 0) & (z >= min_depth_m) & (z <= max_depth_m)
        z = z[keep]
        points = np.empty((z.size, 3), dtype=np.float32)
        points[:, 0] = self._ray_x[keep] * z
        points[:, 1] = self._ray_y[keep] * z
        points[:, 2] = z
        return points, index[keep]


def backproject_depth(
    depth_mm: npt.NDArray[np.uint16],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    depth_scale_m: float = 0.001,
    *,
    stride: int = 1,
    min_depth_m: float = DEFAULT_MIN_DEPTH_M,
    max_depth_m: float = DEFAULT_MAX_DEPTH_M,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """One-off back-projection of a (H, W) uint16 depth image; see ``DepthBackprojector.__call__``.

    For a stream of frames build one ``DepthBackprojector`` and call it per frame instead.
    """
    height, width = depth_mm.shape
    projector = DepthBackprojector(fx, fy, cx, cy, width, height, stride)
    return projector(depth_mm, depth_scale_m, min_depth_m=min_depth_m, max_depth_m=max_depth_m)


def crop_box(points: npt.NDArray[np.floating], lo: npt.ArrayLike, hi: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """(N,) bool mask of the (N, >=3) points whose xyz lie in the axis-aligned box [lo, hi] (inclusive).

    Bounds are compared in the points' dtype; per-column tests are about 5x faster than one (N, 3).
    """
    lo = np.asarray(lo, dtype=points.dtype)
    hi = np.asarray(hi, dtype=points.dtype)
    mask = (points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0])
    for axis in (1, 2):
        mask &= (points[:, axis] >= lo[axis]) & (points[:, axis] <= hi[axis])
    return mask


def crop_box_in_frame(
    points: npt.NDArray[np.floating],
    base_from_frame: npt.NDArray[np.floating],
    lo: npt.ArrayLike,
    hi: npt.ArrayLike,
) -> npt.NDArray[np.bool_]:
    """(N,) bool mask of the points inside a box [lo, hi] that is axis-aligned in another frame.

    Args:
        points: (N, >=3), xyz in the base frame (the robot base for ``global_cloud``).
        base_from_frame: (4, 4) pose of the box's frame in the base frame, e.g. the hand base frame
            for the hand-object crop of the paper.
        lo, hi: (3,) box corners in metres, in the box's frame.
    """
    in_frame = transform_points(invert_pose(base_from_frame), points[:, :3])
    return crop_box(in_frame, lo, hi)


def voxel_downsample(points: npt.NDArray[np.floating], voxel_m: float) -> npt.NDArray[np.floating]:
    """One point per occupied voxel of edge ``voxel_m``: the mean of every channel of its points.

    The grid is anchored at the origin of the points' frame and binned on xyz; extra channels (rgb)
    are averaged with them. Deterministic: output rows are sorted by voxel (x, then y, then z index).

    Args:
        points: (N, C) float, C >= 3, xyz in metres.
    Returns:
        (M, C) in the dtype of ``points``, M <= N.
    """
    if voxel_m <= 0:
        raise ValueError(f"voxel_downsample: voxel_m={voxel_m}, expected > 0")
    if points.shape[0] == 0:
        return points.copy()
    cells = np.floor(points[:, :3] / voxel_m).astype(np.int64)
    cells -= cells.min(axis=0)
    extent = cells.max(axis=0) + 1
    # One int64 key per voxel, ordered x-major; a 1-D unique is several times faster than axis=0.
    keys = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    means = np.empty((counts.size, points.shape[1]), dtype=points.dtype)
    # Per-channel bincount sums in float64: several times faster than np.add.at on (N, C).
    for channel in range(points.shape[1]):
        sums = np.bincount(inverse, weights=points[:, channel], minlength=counts.size)
        means[:, channel] = sums / counts
    return means
