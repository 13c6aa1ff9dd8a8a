"""The object pose a simulated rig knows and a real one does not: the input of the privileged-state policy.

The diagnostic ladder of docs/results.md trains one policy on the robot state plus the task object's pose at
the start of the episode, through the same diffusion head and training loop as DP3 (``models/privileged.py``),
to tell control learning apart from perception. The scripted experts plan from exactly that pose. Only
simulated sessions record it: ``transdex sim record`` writes each object's description into session.json's
``source`` (``<role>_x_m``, ``<role>_y_m``, ``<role>_yaw_rad``), convert keeps ``source`` in each episode's
``extra.session_source``, and the closed loop reads the same description from the scene it set up.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from formats.dataset_zarr import DatasetReader
from formats.errors import FormatError

OBJECT_ROLES = ("glass", "flask")  # the task object: pour's and rotate's glass, shake's flask
OBJECT_POSE_DIM = 4  # x m, y m (base frame), cos yaw, sin yaw


def object_pose(source: Mapping[str, Any]) -> npt.NDArray[np.float32] | None:
    """[x, y, cos yaw, sin yaw] of the task object from a session's ``source``; None when it records none
    (a real session, or pour, whose glass position is drawn relative to the target and not recorded)."""
    for role in OBJECT_ROLES:
        values = [source.get(f"{role}_{name}") for name in ("x_m", "y_m", "yaw_rad")]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            x, y, yaw = (float(v) for v in values)
            return np.array([x, y, np.cos(yaw), np.sin(yaw)], dtype=np.float32)
    return None


def episode_object_poses(reader: DatasetReader) -> npt.NDArray[np.float32]:
    """(T_total, 4): each episode's object pose, repeated over its frames."""
    rows = []
    lengths = np.diff(reader.episode_ends, prepend=0)
    for index, (info, frames) in enumerate(zip(reader.episodes, lengths)):
        source = info.extra.get("session_source")
        pose = object_pose(source) if isinstance(source, Mapping) else None
        if pose is None:
            raise FormatError(
                reader.path,
                f"episodes[{index}].extra.session_source",
                "no object pose",
                "a simulated shake or rotate session's <object>_x_m, _y_m and _yaw_rad",
            )
        rows.append(np.repeat(pose[None], frames, axis=0))
    return np.concatenate(rows) if rows else np.zeros((0, OBJECT_POSE_DIM), dtype=np.float32)
