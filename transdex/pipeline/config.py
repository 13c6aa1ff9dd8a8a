"""Settings of `transdex convert`, one frozen dataclass (JSON round trip through ``transdex.config``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from formats.errors import ConfigError
from transdex.config import config_from_dict, config_to_dict


@dataclass(frozen=True)
class ConvertConfig:
    """What conversion computes per frame of the dataset clock. Lengths in metres, forces in newtons."""

    fps: float = 10.0  # dataset clock (the authors record at 10 Hz)
    global_points: int = 1024  # p of P_g (paper; DP3 uses 512 or 1024)
    hand_object_points: int = 1024  # n of P_ho (authors: 1024 input points to the encoder)
    tactile_points: int = 50  # k, zero-padded (authors' setting)
    tactile_threshold_n: float = 0.1  # a taxel "registers a force" above this normal force
    depth_stride: int = 3  # every 3rd row/column: 34k rays per 640x480 camera, plenty for 1024-point FPS
    min_depth_m: float = 0.1
    max_depth_m: float = 2.0
    # Workspace crop in the arm base frame (objects around x = 0.6 m on a table at z = 0).
    workspace_lo: tuple[float, float, float] = (
        0.15,
        -0.5,
        0.012,
    )  # 12 mm: above the table's depth noise at 1 m (3 sigma)
    workspace_hi: tuple[float, float, float] = (1.05, 0.5, 0.7)
    # Hand-object crop box in the palm frame (x palm normal, y towards the thumb, z along the fingers).
    hand_box_lo: tuple[float, float, float] = (-0.03, -0.12, -0.04)
    hand_box_hi: tuple[float, float, float] = (0.16, 0.12, 0.22)
    icp: bool = True  # register the wrist camera's cloud onto the table camera's (hand-eye error)
    icp_every: int = 10  # frames between ICP updates; the correction is held in between (quasi-static error)
    icp_voxel_m: float = 0.01
    icp_max_correspondence_m: float = 0.03
    icp_min_points: int = 200
    fps_backend: str = "fpsample"  # "fpsample" (bucket FPS) or "open3d" (the benchmark's baseline)
    max_gap_periods: float = 1.5  # a frame whose nearest sample is farther than this many periods is a gap
    min_segment_frames: int = 3  # shorter valid runs between gaps are dropped (and reported)

    def __post_init__(self) -> None:
        if self.fps <= 0:
            raise ConfigError("fps", f"{self.fps}, expected > 0")
        for name in (
            "global_points",
            "hand_object_points",
            "tactile_points",
            "depth_stride",
            "icp_every",
            "min_segment_frames",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(name, f"{getattr(self, name)}, expected >= 1")
        if self.fps_backend not in ("fpsample", "open3d"):
            raise ConfigError("fps_backend", f"{self.fps_backend!r}, expected 'fpsample' or 'open3d'")
        for lo, hi in (("workspace_lo", "workspace_hi"), ("hand_box_lo", "hand_box_hi")):
            if any(a >= b for a, b in zip(getattr(self, lo), getattr(self, hi), strict=True)):
                raise ConfigError(lo, f"{getattr(self, lo)} not below {hi} {getattr(self, hi)}")

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> ConvertConfig:
        return config_from_dict(cls, document)
