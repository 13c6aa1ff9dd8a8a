"""The pre-training corpus (``corpus.zarr``) as batches for the reconstruction network.

Layout read (zarr v2 group written by the corpus generator): ``samples/input_points`` (S, n, 3)
float32 m, ``samples/input_is_object`` (S, n) bool, ``samples/object_points`` (S, m, 3) float32 m,
``samples/category`` (S,) int16, ``samples/shape_index`` (S,) int32, ``samples/split`` (S,) uint8
(0 train, 1 val, 2 test_unseen_shapes, 3 test_unseen_category), ``samples/grasp_index`` (S,) int64,
and root attrs ``transdex_corpus`` = {format_version: 1, categories, held_out_category, ...}.

Per sample (``prepare_sample``): the input is FPS-subsampled to ``num_input_points``, then
normalised to the unit sphere: x' = (x - c) / s with c the centroid of the subsampled input and s
its largest distance to c. The same (c, s) moves the ground-truth object points and the queries are
drawn in that frame, so the input lies in the unit ball, inside [-1, 1]^3 as the paper asks, and
every metric (CD-L2, F-score) is reported in these units.

Sampling is pure functions of (seed, step): ``sampler.batch_positions`` says which corpus rows a rank
reads at a step, and each row's randomness (FPS seed, queries) comes from its global position, so the
batches do not depend on the number of processes, and a resumed run replays them exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from formats.corpus_zarr import SPLIT_SELECTIONS, open_corpus
from formats.errors import ConfigError, FormatError
from transdex.corpus.queries import QueryConfig, make_queries
from transdex.geometry.fps import farthest_point_sample
from transdex.training.sampler import batch_positions, rows_at


@dataclass(frozen=True)
class CorpusDataConfig:
    """How a corpus row becomes a training sample."""

    num_input_points: int = 1024  # FPS of the corpus's n = 2048 input points (authors: 1024)
    queries: QueryConfig = field(default_factory=QueryConfig)
    train_split: str = "train"

    def __post_init__(self) -> None:
        if self.num_input_points < 1:
            raise ConfigError("data.num_input_points", f"{self.num_input_points}, expected >= 1")
        if self.train_split not in SPLIT_SELECTIONS:
            raise ConfigError(
                "data.train_split", f"{self.train_split!r}, expected one of {', '.join(SPLIT_SELECTIONS)}"
            )


@dataclass(frozen=True)
class Corpus:
    """An opened, validated corpus: the zarr group plus its metadata."""

    path: Path
    samples: dict[str, Any]  # the zarr arrays of ``samples/`` by name
    categories: tuple[str, ...]
    held_out_category: str
    num_samples: int
    split: npt.NDArray[np.uint8]
    category: npt.NDArray[np.int16]

    @classmethod
    def open(cls, path: str | Path) -> Corpus:
        """Open ``corpus.zarr`` read-only, checking its metadata and layout (``formats.corpus_zarr.open_corpus``;
        ``validate_corpus`` also reads every sample value)."""
        meta, layout, arrays = open_corpus(path)
        return cls(
            path=Path(path),
            samples=arrays,
            categories=tuple(meta["categories"]),
            held_out_category=meta["held_out_category"],
            num_samples=layout.num_samples,
            split=np.asarray(arrays["split"][:]),
            category=np.asarray(arrays["category"][:]),
        )

    def indices(self, split: str) -> npt.NDArray[np.int64]:
        """Sorted row indices of ``split`` (``train``, ``val``, ``test_unseen_shapes``, ``test_unseen_category``, ``test``)."""
        if split not in SPLIT_SELECTIONS:
            raise ConfigError("split", f"{split!r}, expected one of {', '.join(SPLIT_SELECTIONS)}")
        return np.flatnonzero(np.isin(self.split, SPLIT_SELECTIONS[split])).astype(np.int64)

    def read(self, rows: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
        """(input_points (R, n, 3), object_points (R, m, 3)) of ``rows``, in the given order."""
        unique, inverse = np.unique(rows, return_inverse=True)
        inputs = np.asarray(self.samples["input_points"].oindex[unique])
        objects = np.asarray(self.samples["object_points"].oindex[unique])
        return inputs[inverse], objects[inverse]


@dataclass(frozen=True)
class PretrainSample:
    """One normalised sample; all points in the unit-sphere frame of its input."""

    input_points: npt.NDArray[np.float32]  # (num_input_points, 3)
    object_points: npt.NDArray[np.float32]  # (m, 3) ground truth
    query_points: npt.NDArray[np.float32]  # (Q, 3)
    labels: npt.NDArray[np.int8]  # (Q,) 1 / 0 / -1
    centre: npt.NDArray[np.float64]  # (3,) m, in the corpus frame
    scale: float  # m per normalised unit


def unit_sphere_transform(points: npt.NDArray[np.floating]) -> tuple[npt.NDArray[np.float64], float]:
    """(centre (3,), scale): centroid of ``points`` (N, 3) and their largest distance to it."""
    centre = points.mean(axis=0, dtype=np.float64)
    scale = float(np.linalg.norm(points - centre, axis=1).max())
    return centre, max(scale, 1e-9)


def normalize_input(
    input_points: npt.NDArray[np.float32],
    object_points: npt.NDArray[np.float32],
    num_input_points: int,
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], npt.NDArray[np.float64], float]:
    """FPS the input to ``num_input_points`` and move input and object into its unit-sphere frame."""
    start = int(rng.integers(len(input_points)))
    subsampled = input_points[farthest_point_sample(input_points, num_input_points, start_index=start)]
    centre, scale = unit_sphere_transform(subsampled)
    return (
        ((subsampled - centre) / scale).astype(np.float32),
        ((object_points - centre) / scale).astype(np.float32),
        centre,
        scale,
    )


def prepare_sample(
    input_points: npt.NDArray[np.float32],
    object_points: npt.NDArray[np.float32],
    config: CorpusDataConfig,
    rng: np.random.Generator,
) -> PretrainSample:
    """A training sample from one corpus row: subsample, normalise, then make the queries (queries.py)."""
    inputs, objects, centre, scale = normalize_input(
        input_points, object_points, config.num_input_points, rng
    )
    queries = make_queries(inputs, objects, config.queries, rng)
    return PretrainSample(
        input_points=inputs,
        object_points=objects,
        query_points=queries.points,
        labels=queries.labels,
        centre=centre,
        scale=scale,
    )


def sample_rng(seed: int, position: int) -> np.random.Generator:
    """The generator of the sample at global ``position``: independent of batch size and process count."""
    return np.random.default_rng(np.random.SeedSequence([seed, 1, position]))


@dataclass
class PretrainBatch:
    """Stacked samples as tensors: points (B, n, 3), queries (B, Q, 3), labels (B, Q) int64."""

    points: torch.Tensor
    queries: torch.Tensor
    labels: torch.Tensor

    def to(self, device: torch.device) -> PretrainBatch:
        return PretrainBatch(self.points.to(device), self.queries.to(device), self.labels.to(device))


class PretrainBatches:
    """Batches of the training split for any (step, rank): a pure function of the step."""

    def __init__(self, corpus: Corpus, config: CorpusDataConfig, batch_size: int, seed: int):
        self.corpus, self.config, self.batch_size, self.seed = corpus, config, batch_size, seed
        self.train_rows = corpus.indices(config.train_split)
        if len(self.train_rows) == 0:
            raise FormatError(
                corpus.path,
                "samples/split",
                f"no rows in split {config.train_split!r}",
                "at least one training sample",
            )

    def batch(self, step: int, rank: int = 0, world_size: int = 1) -> PretrainBatch:
        positions = batch_positions(step, self.batch_size, rank, world_size)
        inputs, objects = self.corpus.read(rows_at(positions, self.train_rows, self.seed))
        samples = [
            prepare_sample(i, o, self.config, sample_rng(self.seed, int(p)))
            for i, o, p in zip(inputs, objects, positions)
        ]
        return PretrainBatch(
            points=torch.from_numpy(np.stack([s.input_points for s in samples])),
            queries=torch.from_numpy(np.stack([s.query_points for s in samples])),
            labels=torch.from_numpy(np.stack([s.labels for s in samples]).astype(np.int64)),
        )

    def state(self, step: int) -> dict[str, Any]:
        """The data-order state after ``step`` steps (what a checkpoint records)."""
        return {
            "seed": self.seed,
            "steps_done": step,
            "batch_size": self.batch_size,
            "train_rows": int(len(self.train_rows)),
        }
