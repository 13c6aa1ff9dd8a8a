"""Policy training windows from a converted dataset (``formats.dataset_zarr``), as the policies' batch dict.

A batch holds, per observation key the policy reads, (B, obs_T, ...) frames ending at each sample's current
frame, and the targets ``arm_action`` (B, horizon, 6), ``hand_action`` (B, horizon, 16) and ``action``
(B, horizon, 22), cut from the dataset's ``action``. Which frames: ``sampler.sequence_indices``. The arrays
are read into memory once when they fit (``load="auto"``), else read lazily from zarr batch by batch
(each chunk a batch touches decompressed once per batch).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import torch

from formats.dataset_zarr import DatasetReader
from formats.errors import FormatError
from transdex import keys
from transdex.models.interface import PolicyConfig
from transdex.sim.privileged import episode_object_poses, episode_object_shapes
from transdex.training.sampler import episode_of, sequence_indices

logger = logging.getLogger(__name__)

Load = Literal["auto", "memory", "lazy"]
AUTO_MEMORY_BYTES = 4 * 2**30  # "auto" loads the arrays when they take less than this (uncompressed)
# observation key -> (reader) -> (T_total, ...) array
DERIVED = {keys.OBJECT_POSE: episode_object_poses, keys.OBJECT_SHAPE: episode_object_shapes}


def observation_keys(config: PolicyConfig) -> tuple[str, ...]:
    """The dataset keys a policy config's network reads (docs/policies.md), sorted."""
    return config.observation_keys


@dataclass(frozen=True)
class WindowSpec:
    """The frames of one sample (from the policy config) and how much edge padding a sample may have."""

    obs_T: int
    horizon: int
    action_offset: int
    pad_before: int
    pad_after: int

    @classmethod
    def for_policy(cls, config: PolicyConfig) -> WindowSpec:
        """diffusion_policy's padding: obs_T - 1 frames before the start, pred_T - 1 after the end."""
        return cls(config.obs_T, config.horizon, config.action_offset, config.obs_T - 1, config.pred_T - 1)


def open_arrays(reader: DatasetReader, obs_keys: tuple[str, ...], load: Load = "auto") -> dict[str, Any]:
    """The arrays (T_total, ...) of ``obs_keys`` and ``action``: numpy in memory, or the zarr arrays (lazy).
    A key derived from the episodes' metadata (``DERIVED``) is computed, in memory."""
    derived = {key: DERIVED[key](reader) for key in obs_keys if key in DERIVED}
    wanted = tuple(key for key in (*obs_keys, keys.ACTION) if key not in derived)
    for key in wanted:
        if key not in reader.data:
            raise FormatError(
                reader.path, f"data/{key}", "missing", f"the keys this policy reads: {', '.join(wanted)}"
            )
    nbytes = sum(reader.data[k].nbytes for k in wanted)
    in_memory = load == "memory" or (load == "auto" and nbytes < AUTO_MEMORY_BYTES)
    logger.info(
        "%s %d arrays of %s (%.1f MB)",
        "loading" if in_memory else "lazily reading",
        len(wanted),
        reader.path.name,
        nbytes / 1e6,
    )
    return derived | {
        key: np.asarray(reader.data[key][:]) if in_memory else reader.data[key] for key in wanted
    }


def dataset_stats(reader: DatasetReader, arrays: Mapping[str, Any]) -> dict[str, Any]:
    """The dataset's statistics, plus min / max / mean / std of the derived arrays (for the normalizers)."""
    derived = {
        key: np.asarray(arrays[key], dtype=np.float64).reshape(-1, arrays[key].shape[-1])
        for key in arrays
        if key in DERIVED
    }
    return dict(reader.stats) | {
        key: {
            "min": v.min(0).tolist(),
            "max": v.max(0).tolist(),
            "mean": v.mean(0).tolist(),
            "std": v.std(0).tolist(),
        }
        for key, v in derived.items()
        if len(v)
    }


def _gather(array: Any, frames: npt.NDArray[np.int64]) -> np.ndarray:
    """``array[frames]`` for an index array of any shape; a zarr array is read once per distinct frame."""
    if isinstance(array, np.ndarray):
        return array[frames]
    unique, inverse = np.unique(frames, return_inverse=True)
    return np.asarray(array.oindex[unique])[inverse.reshape(frames.shape)]


class PolicyWindows:
    """The samples of some episodes of a dataset; ``batch(samples)`` gives the policies' batch dict."""

    def __init__(
        self,
        arrays: Mapping[str, Any],
        table: npt.NDArray[np.int64],
        spec: WindowSpec,
        episode_ends: npt.NDArray[np.int64],
        arm_dim: int = 6,
    ):
        # Use PolicyWindows.build; this only stores what it computed.
        self.arrays = arrays
        self.table = table  # (N, obs_T + horizon) global frame indices
        self.spec = spec
        self.arm_dim = arm_dim
        self.current_frames = table[:, spec.obs_T - 1]  # (N,) the frame each sample acts at
        self.sample_episodes = episode_of(episode_ends, self.current_frames)  # (N,)

    @classmethod
    def build(
        cls,
        reader: DatasetReader,
        arrays: Mapping[str, Any],
        spec: WindowSpec,
        episode_mask: npt.NDArray[np.bool_] | None = None,
        arm_dim: int = 6,
    ) -> PolicyWindows:
        """Windows of the episodes of ``reader`` selected by ``episode_mask`` (default: all)."""
        table = sequence_indices(
            reader.episode_ends,
            spec.obs_T,
            spec.horizon,
            spec.action_offset,
            spec.pad_before,
            spec.pad_after,
            episode_mask,
        )
        return cls(arrays, table, spec, reader.episode_ends, arm_dim)

    def __len__(self) -> int:
        return len(self.table)

    def evenly_spaced(self, count: int | None) -> npt.NDArray[np.int64]:
        """Up to ``count`` sample indices spread evenly over all samples (all of them with None)."""
        if count is None or count >= len(self):
            return np.arange(len(self), dtype=np.int64)
        return np.unique(np.linspace(0, len(self) - 1, count).round().astype(np.int64))

    def batch(self, samples: npt.ArrayLike) -> dict[str, torch.Tensor]:
        """Observations (B, obs_T, ...) per key and targets (B, horizon, ...): float32, masks stay bool."""
        rows = self.table[np.asarray(samples, dtype=np.int64)]
        obs_frames, target_frames = rows[:, : self.spec.obs_T], rows[:, self.spec.obs_T :]
        out = {}
        for key, array in self.arrays.items():
            values = _gather(array, target_frames if key == keys.ACTION else obs_frames)
            out[key] = torch.from_numpy(
                values if values.dtype == np.bool_ else values.astype(np.float32, copy=False)
            )
        action = out[keys.ACTION]  # (B, horizon, 22)
        out[keys.ARM_ACTION], out[keys.HAND_ACTION] = action[..., : self.arm_dim], action[..., self.arm_dim :]
        return out
