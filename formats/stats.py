"""Per-channel normalisation statistics of a dataset array, accumulated in one streaming pass.

A channel is one index of the array's last axis: for ``point_cloud`` (T, p, 6) the six channels are
x, y, z, r, g, b and every point of every frame is one sample of each.

- ``min``, ``max``: exact.
- ``mean``, ``std``: float64, merged batch by batch with Chan et al.'s pairwise update (no
  cancellation from raw sums of squares); ``std`` is the population std (ddof=0).
- ``q01``, ``q50``, ``q99``: exact (``np.quantile``, linear interpolation) while the number of
  samples is at most ``reservoir_size``. Beyond that they come from a fixed subsample of
  ``reservoir_size`` samples: the samples whose global index has the smallest splitmix64 hash
  (bottom-k sampling). The subsample is uniform, does not depend on how the samples were split into
  batches, and needs no random generator, so the same data always gives the same bytes. With the
  default 131072 samples the rank error of q01 is about sqrt(0.01 * 0.99 / 131072) = 0.03 %.

Memory is O(batch + reservoir_size * channels), independent of the dataset's size.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

# Name in the metadata -> quantile level.
QUANTILES: dict[str, float] = {"q01": 0.01, "q50": 0.50, "q99": 0.99}
STAT_NAMES: tuple[str, ...] = ("min", "max", "mean", "std", *QUANTILES)

DEFAULT_RESERVOIR_SIZE = 2**17  # 131072 samples: 6 MB for 6 channels, q01 rank error 0.03 %


def _splitmix64(index: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    # A bijection on uint64, so every sample index gets a distinct priority (no ties to break).
    with np.errstate(over="ignore"):
        z = index + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


class RunningStats:
    """Streaming min / max / mean / std / quantiles of each of ``num_channels`` channels."""

    def __init__(self, num_channels: int, reservoir_size: int = DEFAULT_RESERVOIR_SIZE):
        if num_channels < 1 or reservoir_size < 1:
            raise ValueError(f"num_channels {num_channels} and reservoir_size {reservoir_size} must be >= 1")
        self.num_channels = num_channels
        self.reservoir_size = reservoir_size
        self.count = 0
        self._min = np.full(num_channels, np.inf)
        self._max = np.full(num_channels, -np.inf)
        self._mean = np.zeros(num_channels)
        self._m2 = np.zeros(num_channels)  # sum of squared deviations from the mean
        self._priority = np.empty(0, dtype=np.uint64)
        self._reservoir = np.empty((0, num_channels))

    def update(self, values: npt.ArrayLike) -> None:
        """Add samples ``values``, shape (N, num_channels), any real dtype (used as float64)."""
        x = np.asarray(values, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.num_channels:
            raise ValueError(f"values of shape {x.shape}, expected (N, {self.num_channels})")
        n = x.shape[0]
        if n == 0:
            return
        np.minimum(self._min, x.min(axis=0), out=self._min)
        np.maximum(self._max, x.max(axis=0), out=self._max)

        batch_mean = x.mean(axis=0)
        batch_m2 = np.square(x - batch_mean).sum(axis=0)
        total = self.count + n
        delta = batch_mean - self._mean
        self._mean = self._mean + delta * (n / total)
        self._m2 = self._m2 + batch_m2 + np.square(delta) * (self.count * n / total)

        priority = _splitmix64(np.arange(self.count, total, dtype=np.uint64))
        if self._priority.size == self.reservoir_size:
            entering = priority < self._priority.max()
            priority, x = priority[entering], x[entering]
        priority = np.concatenate([self._priority, priority])
        reservoir = np.concatenate([self._reservoir, x])
        if priority.size > self.reservoir_size:
            keep = np.argpartition(priority, self.reservoir_size - 1)[: self.reservoir_size]
            priority, reservoir = priority[keep], reservoir[keep]
        self._priority, self._reservoir = priority, reservoir
        self.count = total

    def state(self) -> dict[str, npt.NDArray]:
        """Everything ``update`` carries from batch to batch, as arrays: ``from_state`` resumes from it, and the
        resumed pass gives the same bytes as one that never stopped."""
        # count as (1,): a 0-d array does not round-trip every store
        return {
            "count": np.array([self.count], dtype=np.int64),
            "min": self._min,
            "max": self._max,
            "mean": self._mean,
            "m2": self._m2,
            "priority": self._priority,
            "reservoir": self._reservoir,
        }

    @classmethod
    def from_state(
        cls, state: Mapping[str, npt.NDArray], reservoir_size: int = DEFAULT_RESERVOIR_SIZE
    ) -> RunningStats:
        """The stats ``state()`` returned; ValueError on arrays of other shapes or dtypes than it writes."""
        channels = np.shape(state["min"])[0] if np.ndim(state["min"]) == 1 else 0
        stats = cls(max(channels, 1), reservoir_size)
        count, reservoir = np.asarray(state["count"]), np.asarray(state["reservoir"])
        kept = min(int(count[0]), reservoir_size) if count.shape == (1,) and count.dtype == np.int64 else -1
        expected = {
            "min": ((channels,), np.float64),
            "max": ((channels,), np.float64),
            "mean": ((channels,), np.float64),
            "m2": ((channels,), np.float64),
            "priority": ((kept,), np.uint64),
            "reservoir": ((kept, channels), np.float64),
        }
        for name, (shape, dtype) in expected.items():
            value = np.asarray(state[name])
            if channels == 0 or kept < 0 or value.shape != shape or value.dtype != dtype:
                raise ValueError(
                    f"stats state {name!r}: shape {value.shape} {value.dtype}, expected {shape} {dtype}"
                )
        stats.count = int(count[0])
        stats._min, stats._max = np.array(state["min"]), np.array(state["max"])
        stats._mean, stats._m2 = np.array(state["mean"]), np.array(state["m2"])
        stats._priority, stats._reservoir = np.array(state["priority"]), np.array(reservoir)
        return stats

    @property
    def exact_quantiles(self) -> bool:
        """Whether every sample is still in the reservoir (quantiles are then exact)."""
        return self.count <= self.reservoir_size

    def _require_samples(self) -> None:
        if self.count == 0:
            raise ValueError("no samples: statistics of an empty set are undefined")

    @property
    def min(self) -> npt.NDArray[np.float64]:
        self._require_samples()
        return self._min.copy()

    @property
    def max(self) -> npt.NDArray[np.float64]:
        self._require_samples()
        return self._max.copy()

    @property
    def mean(self) -> npt.NDArray[np.float64]:
        self._require_samples()
        return self._mean.copy()

    @property
    def std(self) -> npt.NDArray[np.float64]:
        self._require_samples()
        return np.sqrt(self._m2 / self.count)

    def quantile(self, level: float) -> npt.NDArray[np.float64]:
        """The ``level`` quantile (0..1) of each channel, shape (num_channels,)."""
        self._require_samples()
        return np.quantile(self._reservoir, level, axis=0)


def stats_to_dict(stats: RunningStats) -> dict[str, list[float]]:
    """The statistics as JSON-ready lists of floats, one per channel, keyed by ``STAT_NAMES``."""
    values = {"min": stats.min, "max": stats.max, "mean": stats.mean, "std": stats.std}
    values.update({name: stats.quantile(level) for name, level in QUANTILES.items()})
    return {name: [float(v) for v in values[name]] for name in STAT_NAMES}
