"""Per-frame cost of building clouds from depth: back-projection, transform + crop, voxels, FPS, ICP.

Examples:
    .venv/bin/python benchmarks/clouds.py
    .venv/bin/python benchmarks/clouds.py --json

A synthetic 640x480 scene (table plane, two boxes, two spheres) is ray-cast from two cameras.
Each row is timed as the median of several runs; ``speedup`` is the group's baseline time divided by
the row's, both measured in this run. Baselines: a per-frame meshgrid back-projection, a
homogeneous (N, 4) matmul, open3d's voxel grid, a naive numpy FPS loop and point-to-point ICP.
The ICP source is the second camera's cloud moved by a 1 cm / 1 degree calibration error; the
printed errors are what is left of it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import open3d as o3d

from transdex.geometry.fps import farthest_point_sample
from transdex.geometry.pointcloud import DepthBackprojector, crop_box, voxel_downsample
from transdex.geometry.registration import register_icp
from transdex.geometry.transforms import transform_points

WIDTH, HEIGHT, FX, FY, CX, CY = 640, 480, 615.0, 615.0, 319.5, 239.5  # D435 colour-aligned, roughly
BOXES = [
    ((0.05, -0.10, 0.0), (0.15, 0.02, 0.12)),
    ((-0.20, 0.05, 0.0), (-0.10, 0.20, 0.05)),
    ((-0.15, -0.20, 0.0), (-0.05, -0.12, 0.08)),
    ((0.10, 0.10, 0.0), (0.14, 0.22, 0.15)),
]
SPHERES = [((-0.05, 0.15, 0.06), 0.06), ((0.20, 0.15, 0.04), 0.04), ((0.0, -0.05, 0.03), 0.03)]
# The workspace both cameras see whole: beyond it the table's visible edges differ per camera, and
# ICP would slide the plane to match those edges.
CROP_LO, CROP_HI = (-0.25, -0.25, -0.01), (0.25, 0.25, 0.4)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_camera of an optical frame (z forward, y down) at eye looking at target."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    pose[:3, 3] = eye
    return pose


def render_depth_mm(world_from_camera: np.ndarray) -> np.ndarray:
    """(480, 640) uint16 depth in mm of the scene ray-cast from the camera; 0 where nothing is hit."""
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    rays_cam = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones(u.shape)], axis=-1).reshape(-1, 3)
    rays = rays_cam @ world_from_camera[:3, :3].T  # world direction per unit camera z
    origin = world_from_camera[:3, 3]
    z = np.full(rays.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        table = -origin[2] / rays[:, 2]
        hit = (
            (table > 0)
            & (np.abs(origin[0] + table * rays[:, 0]) < 0.5)
            & (np.abs(origin[1] + table * rays[:, 1]) < 0.5)
        )
        z = np.where(hit, table, z)
        for lo, hi in BOXES:
            t0 = (np.asarray(lo) - origin) / rays
            t1 = (np.asarray(hi) - origin) / rays
            near = np.nanmax(np.minimum(t0, t1), axis=1)
            far = np.nanmin(np.maximum(t0, t1), axis=1)
            z = np.where((near <= far) & (near > 0), np.minimum(z, near), z)
        for centre, radius in SPHERES:
            oc = origin - np.asarray(centre)
            a = np.sum(rays * rays, axis=1)
            b = 2 * rays @ oc
            disc = b * b - 4 * a * (oc @ oc - radius**2)
            t = (-b - np.sqrt(disc)) / (2 * a)
            z = np.where((disc >= 0) & (t > 0), np.minimum(z, t), z)
    depth = np.where(np.isfinite(z), np.round(z * 1000), 0)
    return np.clip(depth, 0, 65535).astype(np.uint16).reshape(HEIGHT, WIDTH)


def backproject_meshgrid(depth_mm: np.ndarray) -> np.ndarray:
    """Baseline: rebuild the pixel grid and divide by the intrinsics on every frame."""
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    z = depth_mm.astype(np.float32) / 1000
    keep = (z >= 0.1) & (z <= 2.0)
    return np.stack([(u[keep] - CX) * z[keep] / FX, (v[keep] - CY) * z[keep] / FY, z[keep]], axis=1)


def fps_naive(points: np.ndarray, n: int) -> np.ndarray:
    """Baseline: the textbook FPS loop, one full distance update per sample."""
    chosen = np.zeros(n, dtype=np.int64)
    distance = np.full(points.shape[0], np.inf, dtype=np.float32)
    for k in range(1, n):
        distance = np.minimum(distance, np.sum((points - points[chosen[k - 1]]) ** 2, axis=1))
        chosen[k] = int(np.argmax(distance))
    return chosen


def median_ms(function: Callable[[], object], repeats: int) -> float:
    function()  # warm-up: first-call allocations and imports
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def run(rng: np.random.Generator) -> dict[str, object]:
    """Measure every row; returns {"rows": [...], "counts": {...}, "icp": {...}}."""
    world_from_cameras = [
        look_at(np.array([0.6, -0.3, 0.5]), np.zeros(3)),
        look_at(np.array([-0.4, -0.6, 0.6]), np.zeros(3)),
    ]
    depths = [render_depth_mm(pose) for pose in world_from_cameras]
    projector_1 = DepthBackprojector(FX, FY, CX, CY, WIDTH, HEIGHT, stride=1)
    projector_2 = DepthBackprojector(FX, FY, CX, CY, WIDTH, HEIGHT, stride=2)
    camera_points, _ = projector_1(depths[0])
    world_points = transform_points(world_from_cameras[0], camera_points)
    cropped = world_points[crop_box(world_points, CROP_LO, CROP_HI)]
    fps_input = cropped[rng.choice(cropped.shape[0], size=min(100_000, cropped.shape[0]), replace=False)]
    open3d_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cropped.astype(np.float64)))
    open3d_fps_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(fps_input.astype(np.float64)))

    # Second camera's cloud, expressed through a calibration off by about 1 cm and 1 degree.
    clouds = []
    for depth, pose in zip(depths, world_from_cameras, strict=True):
        points, _ = projector_2(depth)
        world = transform_points(pose, points)
        clouds.append(world[crop_box(world, CROP_LO, CROP_HI)])
    error = np.eye(4)
    angle = np.deg2rad(1.0)
    error[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    error[:3, 3] = [0.008, -0.006, 0.004]
    source = transform_points(error, clouds[1])

    def homogeneous_crop() -> np.ndarray:
        moved = (
            np.column_stack([camera_points, np.ones(camera_points.shape[0], np.float32)])
            @ world_from_cameras[0].T
        )[:, :3]
        return moved[crop_box(moved, CROP_LO, CROP_HI)]

    def ours_crop() -> np.ndarray:
        moved = transform_points(world_from_cameras[0], camera_points)
        return moved[crop_box(moved, CROP_LO, CROP_HI)]

    icp_kwargs = {"max_correspondence_m": 0.03, "max_iterations": 30, "voxel_m": 0.005}
    variants = {
        "point_to_point": {"point_to_plane": False},
        "point_to_plane": {"point_to_plane": True, "robust_kernel_m": None},
        "point_to_plane_tukey": {"point_to_plane": True},
    }
    groups: list[tuple[str, list[tuple[str, Callable[[], object], int]]]] = [
        (
            "backproject",
            [
                ("meshgrid per frame, stride 1 (baseline)", lambda: backproject_meshgrid(depths[0]), 10),
                ("DepthBackprojector stride 1", lambda: projector_1(depths[0]), 10),
                ("DepthBackprojector stride 2", lambda: projector_2(depths[0]), 10),
            ],
        ),
        (
            "transform+crop",
            [
                ("homogeneous (N,4) matmul (baseline)", homogeneous_crop, 10),
                ("transform_points + crop_box", ours_crop, 10),
            ],
        ),
        (
            "voxel 5 mm",
            [
                ("open3d voxel_down_sample (baseline)", lambda: open3d_cloud.voxel_down_sample(0.005), 5),
                ("voxel_downsample (numpy)", lambda: voxel_downsample(cropped, 0.005), 5),
            ],
        ),
        (
            "fps 1024",
            [
                ("naive numpy loop (baseline)", lambda: fps_naive(fps_input, 1024), 1),
                ("fpsample kdline (ours)", lambda: farthest_point_sample(fps_input, 1024), 5),
                (
                    "open3d farthest_point_down_sample",
                    lambda: open3d_fps_cloud.farthest_point_down_sample(1024),
                    3,
                ),
            ],
        ),
        (
            "icp 2 cameras",
            [
                (
                    "point-to-point (baseline)",
                    lambda: register_icp(source, clouds[0], **variants["point_to_point"], **icp_kwargs),
                    3,
                ),
                (
                    "point-to-plane",
                    lambda: register_icp(source, clouds[0], **variants["point_to_plane"], **icp_kwargs),
                    3,
                ),
                (
                    "point-to-plane + Tukey 5 mm (ours)",
                    lambda: register_icp(source, clouds[0], **icp_kwargs),
                    3,
                ),
            ],
        ),
    ]
    rows = []
    for group, entries in groups:
        baseline_ms = None
        for name, function, repeats in entries:
            ms = median_ms(function, repeats)
            baseline_ms = ms if baseline_ms is None else baseline_ms
            rows.append(
                {"group": group, "name": name, "ms": round(ms, 3), "speedup": round(baseline_ms / ms, 2)}
            )
    icp = {}
    for label, variant in variants.items():
        result = register_icp(source, clouds[0], **variant, **icp_kwargs)
        residual = result.target_from_source @ error
        icp[label] = {
            "fitness": round(result.fitness, 4),
            "inlier_rmse_mm": round(result.inlier_rmse * 1000, 3),
            "translation_error_mm": round(float(np.linalg.norm(residual[:3, 3])) * 1000, 3),
            "rotation_error_deg": round(
                float(np.rad2deg(np.arccos(np.clip((np.trace(residual[:3, :3]) - 1) / 2, -1, 1)))), 4
            ),
        }
    counts = {
        "stride1_points": int(camera_points.shape[0]),
        "cropped_points": int(cropped.shape[0]),
        "fps_input_points": int(fps_input.shape[0]),
        "voxel_points": int(voxel_downsample(cropped, 0.005).shape[0]),
        "icp_source_points": int(source.shape[0]),
        "icp_target_points": int(clouds[0].shape[0]),
    }
    return {"rows": rows, "counts": counts, "icp": icp}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--seed", type=int, default=0, help="seed of the FPS input subsample")
    args = parser.parse_args()
    report = run(np.random.default_rng(args.seed))
    if args.json:
        print(json.dumps(report))
        return
    print(f"{'group':<16} {'method':<42} {'ms/frame':>10} {'speedup':>8}")
    for row in report["rows"]:
        print(f"{row['group']:<16} {row['name']:<42} {row['ms']:>10.2f} {row['speedup']:>7.2f}x")
    print("points:", ", ".join(f"{k} {v}" for k, v in report["counts"].items()), file=sys.stderr)
    for label, numbers in report["icp"].items():
        print(f"icp {label}: " + ", ".join(f"{k} {v}" for k, v in numbers.items()))


if __name__ == "__main__":
    main()
