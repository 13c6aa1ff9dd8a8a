"""The query points of the reconstruction pre-training and their labels (paper, Method, "Query Point
Generation and Decoder").

Queries are the object's surface points (positives) plus dense random points in the padded bounding
box of the input and the object (negatives); the hand is a negative like any other point off the
object. Two rules decide what happens to a negative that falls on the object's surface:

- ``"relabel"`` (the paper's rule, the default): a negative whose distance to the nearest positive
  is below the minimum distance between two positives is relabelled positive (label 1). It is the
  rule the paper states, so it is what "reproducing the paper" means here.
- ``"ignore"`` (the authors' public code): a negative closer to the object than
  ``ignore_factor`` (0.5) times the mean nearest-neighbour spacing of the object points gets label
  -1 and is left out of the loss. This removes the ambiguous shell of thickness ~ half a point
  spacing instead of calling a few of its points positive.

With positives taken by FPS (spread evenly) the paper's threshold is about the FPS spacing, so the
relabelled shell is thin and both rules give nearly the same labels; the difference matters when
the positives are the raw, uniformly random surface samples, whose minimum spacing is tiny.
Distances use scipy's cKDTree. Labels are int8: 1 object, 0 not object, -1 ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from formats.errors import ConfigError
from transdex.geometry.fps import farthest_point_sample

POSITIVE, NEGATIVE, IGNORED = 1, 0, -1


@dataclass(frozen=True)
class QueryConfig:
    """How many query points of each kind, in which box, labelled by which rule."""

    num_positive: int = 1000  # authors: 1000 = FPS of the object points
    num_negative: int = 7200  # authors: 7200 uniform in the input's bounding box
    box_padding: float = 0.1  # each side of the box grows by this fraction of its extent
    rule: Literal["relabel", "ignore"] = "relabel"  # "relabel" = paper's rule (module docstring)
    ignore_factor: float = 0.5  # authors: ignore negatives closer than 0.5 x mean object NN spacing

    def __post_init__(self) -> None:
        if self.num_positive < 2:
            raise ConfigError(
                "num_positive", f"{self.num_positive}, expected >= 2 (the rule needs a spacing)"
            )
        if self.num_negative < 0:
            raise ConfigError("num_negative", f"{self.num_negative}, expected >= 0")
        if self.box_padding < 0:
            raise ConfigError("box_padding", f"{self.box_padding}, expected >= 0")
        if self.ignore_factor <= 0:
            raise ConfigError("ignore_factor", f"{self.ignore_factor}, expected > 0")

    @property
    def num_queries(self) -> int:
        return self.num_positive + self.num_negative


@dataclass(frozen=True)
class Queries:
    """Query points (Q, 3) float32, in the frame of the inputs, and labels (Q,) int8 in {1, 0, -1}."""

    points: npt.NDArray[np.float32]
    labels: npt.NDArray[np.int8]


def padded_box(
    points: npt.NDArray[np.floating], padding: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(low, high), each (3,): the axis-aligned box of ``points`` (N, 3) grown by ``padding`` x extent per side."""
    low, high = points.min(axis=0).astype(np.float64), points.max(axis=0).astype(np.float64)
    grow = padding * (high - low)
    return low - grow, high + grow


def uniform_in_box(
    low: npt.NDArray[np.float64], high: npt.NDArray[np.float64], n: int, rng: np.random.Generator
) -> npt.NDArray[np.float32]:
    """(n, 3) float32 points uniform in the box [low, high]."""
    return rng.uniform(low, high, size=(n, 3)).astype(np.float32)


def label_negatives(
    negatives: npt.NDArray[np.floating],
    positives: npt.NDArray[np.floating],
    object_points: npt.NDArray[np.floating],
    config: QueryConfig,
) -> npt.NDArray[np.int8]:
    """Labels (N,) int8 of candidate negatives (N, 3) under ``config.rule``.

    ``positives`` (P, 3) are the positive queries (the paper's rule measures against them);
    ``object_points`` (M, 3) is the dense object surface (the authors' rule measures its spacing).
    """
    labels = np.full(len(negatives), NEGATIVE, dtype=np.int8)
    if len(negatives) == 0:
        return labels
    if config.rule == "relabel":
        tree = cKDTree(positives)
        # k=2: the nearest neighbour of a positive within its own set is itself.
        spacing, _ = tree.query(positives, k=2)
        threshold = float(spacing[:, 1].min())
        distance, _ = tree.query(negatives, k=1)
        labels[distance < threshold] = POSITIVE
    else:
        tree = cKDTree(object_points)
        spacing, _ = tree.query(object_points, k=2)
        threshold = config.ignore_factor * float(spacing[:, 1].mean())
        distance, _ = tree.query(negatives, k=1)
        labels[distance < threshold] = IGNORED
    return labels


def make_queries(
    input_points: npt.NDArray[np.floating],
    object_points: npt.NDArray[np.floating],
    config: QueryConfig,
    rng: np.random.Generator,
) -> Queries:
    """The query points of one sample: FPS positives of the object, then labelled box negatives.

    Args:
        input_points: (n, 3) the (noisy) hand-object cloud, any frame; only its box is used.
        object_points: (m, 3) ground-truth object surface samples in the same frame.
        config: counts, box padding, labelling rule.
        rng: the only source of randomness (FPS seed and the uniform negatives).

    Returns:
        ``Queries`` with positives first (``num_positive``), then negatives (``num_negative``).
    """
    start = int(rng.integers(len(object_points)))
    positives = object_points[farthest_point_sample(object_points, config.num_positive, start_index=start)]
    low, high = padded_box(np.concatenate([input_points, object_points]), config.box_padding)
    negatives = uniform_in_box(low, high, config.num_negative, rng)
    labels = np.concatenate(
        [
            np.full(config.num_positive, POSITIVE, dtype=np.int8),
            label_negatives(negatives, positives, object_points, config),
        ]
    )
    points = np.concatenate([positives.astype(np.float32), negatives])
    return Queries(points=points, labels=labels)
