"""What a simulated rig knows of the task object and a real one does not: the privileged-state policy's input.

The diagnostic ladder of docs/results.md trains one policy on the robot state plus the task object's pose at
the start of the episode and its shape, through the same diffusion head and training loop as DP3
(``models/privileged.py``), to tell control learning apart from perception. The scripted experts plan from
exactly these: the pose, and the glass's rim height, mouth and widest radii and neck height (shake pinches
the neck halfway up it: the pinch heights of 30 demonstrations span 47 mm; rotate spans the cup's widest radius).
Only simulated sessions record them: ``transdex sim record`` writes each object's description into
session.json's ``source`` (``<role>_x_m``, ``<role>_y_m``, ``<role>_yaw_rad``, ``<role>_category``,
``<role>_shape_index``), convert keeps ``source`` in each episode's ``extra.session_source``, and the closed
loop reads the same description from the scene it set up.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from formats.dataset_zarr import DatasetReader
from formats.errors import FormatError
from transdex.sim.glassware import CATEGORIES, max_radius, mouth_radius, rim_height, sample_glass

OBJECT_ROLES = ("glass", "flask")  # the task object: pour's and rotate's glass, shake's flask
OBJECT_POSE_DIM = 4  # x m, y m (base frame), cos yaw, sin yaw
OBJECT_SHAPE_DIM = 4  # rim height, mouth radius, widest radius, neck height (0 without a neck), m
GLASS_SEED = (
    0  # every expert's sample_glass corpus seed, for a source that does not record ``<role>_glass_seed``
)


def object_pose(source: Mapping[str, Any]) -> npt.NDArray[np.float32] | None:
    """[x, y, cos yaw, sin yaw] of the task object from a session's ``source``; None when it records none
    (a real session, or pour, whose glass position is drawn relative to the target and not recorded)."""
    for role in OBJECT_ROLES:
        values = [source.get(f"{role}_{name}") for name in ("x_m", "y_m", "yaw_rad")]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            x, y, yaw = (float(v) for v in values)
            return np.array([x, y, np.cos(yaw), np.sin(yaw)], dtype=np.float32)
    return None


def object_shape(source: Mapping[str, Any]) -> npt.NDArray[np.float32] | None:
    """[rim height, mouth radius, widest radius, neck height] (m) of the task object, rebuilt from the glass
    its ``source`` names (category and shape index); None when it names none."""
    for role in OBJECT_ROLES:
        category, index = source.get(f"{role}_category"), source.get(f"{role}_shape_index")
        seed = source.get(f"{role}_glass_seed", GLASS_SEED)
        if category in CATEGORIES and all(type(v) is int and v >= 0 for v in (index, seed)):
            spec = sample_glass(category, index, seed)
            neck = float(dict(spec.parameters).get("neck_height_m", 0.0))
            return np.array([rim_height(spec), mouth_radius(spec), max_radius(spec), neck], dtype=np.float32)
    return None


def episode_object_poses(reader: DatasetReader) -> npt.NDArray[np.float32]:
    """(T_total, 4): each episode's object pose, repeated over its frames."""
    return _per_episode(reader, object_pose, OBJECT_POSE_DIM, "<object>_x_m, _y_m and _yaw_rad")


def episode_object_shapes(reader: DatasetReader) -> npt.NDArray[np.float32]:
    """(T_total, 4): each episode's object shape, repeated over its frames."""
    return _per_episode(reader, object_shape, OBJECT_SHAPE_DIM, "<object>_category and _shape_index")


def _per_episode(
    reader: DatasetReader,
    read: Callable[[Mapping[str, Any]], npt.NDArray[np.float32] | None],
    dim: int,
    expected: str,
) -> npt.NDArray[np.float32]:
    rows = []
    lengths = np.diff(reader.episode_ends, prepend=0)
    for index, (info, frames) in enumerate(zip(reader.episodes, lengths)):
        source = info.extra.get("session_source")
        value = read(source) if isinstance(source, Mapping) else None
        if value is None:
            raise FormatError(
                reader.path,
                f"episodes[{index}].extra.session_source",
                f"no object {read.__name__.removeprefix('object_')}",
                f"a simulated shake or rotate session's {expected}",
            )
        rows.append(np.repeat(value[None], frames, axis=0))
    return np.concatenate(rows) if rows else np.zeros((0, dim), dtype=np.float32)
