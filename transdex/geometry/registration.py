"""Fine rigid registration of two clouds by ICP (open3d), to absorb hand-eye calibration error.

The paper unifies the two cameras' clouds in the robot base frame and then refines with ICP
(Method, "Point Cloud Processing"). The calibration gives ``init``; ICP corrects the last few
millimetres and degrees.

Variant: point-to-plane by default. Table-top scenes are dominated by the table plane, along which
point-to-point ICP slides and converges slowly (tens of iterations), while point-to-plane converges
in a few and is more accurate on surfaces. It needs target normals, estimated once on the
voxel-downsampled target (a few ms for about 10k points), and it is the variant open3d lets carry a
robust kernel. The kernel matters with two cameras: each sees surfaces the other does not
(occlusion shadows behind objects, about 10% of points more than 4 cm from the other cloud), and
plain least squares slides the table plane by 1-2 cm to fit them. A Tukey loss of 5 mm gives
those pairs zero weight; on ``benchmarks/clouds.py``'s two-camera scene it recovers a 1 cm / 1 degree
calibration error to about 0.5 mm / 0.03 degree, where unweighted point-to-plane ends 26 mm off
and point-to-point 6 mm / 1 degree off.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import open3d as o3d

from transdex.geometry.pointcloud import voxel_downsample

logger = logging.getLogger(__name__)

# Fewer points than this after downsampling cannot constrain 6 DoF robustly (a plane patch of a few
# voxels); ICP is skipped and ``init`` returned unconverged.
MIN_POINTS = 30
# Normals from neighbours within this many voxels (open3d hybrid search, at most _NORMAL_NEIGHBOURS).
_NORMAL_RADIUS_VOXELS = 3.0
_NORMAL_NEIGHBOURS = 30


@dataclass(frozen=True)
class IcpResult:
    """Outcome of ``register_icp``."""

    target_from_source: npt.NDArray[np.float64]  # (4, 4) pose mapping source points onto the target
    fitness: float  # fraction of downsampled source points with a correspondence within max_correspondence_m
    inlier_rmse: float  # RMS distance of those correspondences, metres
    converged: bool  # ICP ran and fitness >= min_fitness; False means "fall back to init"


def _to_open3d(points: npt.NDArray[np.float64]) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))


def register_icp(
    source: npt.NDArray[np.floating],
    target: npt.NDArray[np.floating],
    *,
    init: npt.NDArray[np.floating] | None = None,
    max_correspondence_m: float = 0.02,
    max_iterations: int = 30,
    voxel_m: float | None = 0.005,
    point_to_plane: bool = True,
    robust_kernel_m: float | None = 0.005,
    min_fitness: float = 0.3,
) -> IcpResult:
    """Rigid pose ``target_from_source`` that best lays ``source`` onto ``target``.

    Args:
        source, target: (N, >=3) and (M, >=3) float, xyz in metres in a common frame (e.g. both in the
            robot base frame via calibration); non-finite rows are ignored.
        init: (4, 4) initial guess, identity when None.
        max_correspondence_m: largest source-target distance paired; a few times the calibration
            error (2 cm for a hand-eye calibration good to about 1 cm).
        max_iterations: ICP iteration limit.
        voxel_m: both clouds are voxel-downsampled to this edge first (speed); None keeps them.
        point_to_plane: point-to-plane (default, see module docstring) or point-to-point.
        robust_kernel_m: Tukey loss scale of point-to-plane, metres; pairs farther apart weigh
            nothing. None: plain least squares. Point-to-point ignores it (open3d has no kernel there).
        min_fitness: fitness below this marks the result unconverged (too little overlap).

    Returns:
        ``IcpResult``. With fewer than ``MIN_POINTS`` usable points on either side, or a non-finite
        result, it holds ``init`` with fitness 0, rmse inf and ``converged=False``; it never raises
        on degenerate clouds.
    """
    initial = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    source_xyz = _prepare(source, voxel_m)
    target_xyz = _prepare(target, voxel_m)
    failed = IcpResult(initial.copy(), 0.0, float("inf"), False)
    if source_xyz.shape[0] < MIN_POINTS or target_xyz.shape[0] < MIN_POINTS:
        logger.debug("icp skipped: %d source, %d target points", source_xyz.shape[0], target_xyz.shape[0])
        return failed
    source_cloud = _to_open3d(source_xyz)
    target_cloud = _to_open3d(target_xyz)
    if point_to_plane:
        spacing = voxel_m if voxel_m is not None else max_correspondence_m / 4
        target_cloud.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=_NORMAL_RADIUS_VOXELS * spacing, max_nn=_NORMAL_NEIGHBOURS
            )
        )
        if robust_kernel_m is None:
            estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane()
        else:
            kernel = o3d.pipelines.registration.TukeyLoss(k=robust_kernel_m)
            estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane(kernel)
    else:
        estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    criteria = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=max_iterations)
    result = o3d.pipelines.registration.registration_icp(
        source_cloud, target_cloud, max_correspondence_m, initial, estimation, criteria
    )
    transform = np.asarray(result.transformation, dtype=np.float64)
    if not np.all(np.isfinite(transform)):
        return failed
    fitness = float(result.fitness)
    rmse = float(result.inlier_rmse) if fitness > 0 else float("inf")
    return IcpResult(transform, fitness, rmse, fitness >= min_fitness)


def _prepare(points: npt.NDArray[np.floating], voxel_m: float | None) -> npt.NDArray[np.float64]:
    """(K, 3) float64 finite xyz, voxel-downsampled when ``voxel_m`` is set."""
    xyz = np.asarray(points[:, :3], dtype=np.float64) if points.ndim == 2 else np.zeros((0, 3))
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    if voxel_m is not None and xyz.shape[0] > 0:
        xyz = voxel_downsample(xyz, voxel_m)
    return xyz
