"""Pinhole camera intrinsics, the one type shared by the RealSense bags, the rig file and the simulator."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from formats.errors import ConfigError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one image stream, in pixels (OpenCV K / camera_info K, no distortion kept)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.fx <= 0 or self.fy <= 0:
            raise ConfigError("fx", f"fx={self.fx}, fy={self.fy}, expected > 0")
        if self.width <= 0 or self.height <= 0:
            raise ConfigError("width", f"{self.width}x{self.height}, expected a positive image size")

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        """(3, 3) OpenCV camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
