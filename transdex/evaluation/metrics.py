"""Point-cloud distances for reconstruction: CD-L2 and F-score (scipy cKDTree nearest neighbours).

CD-L2 follows the authors' metric: mean squared nearest-neighbour distance pred -> gt plus the
same gt -> pred (a sum of two means, no 1/2). Both are in the units of the clouds given: the
evaluation passes unit-sphere-normalised clouds (``corpus_dataset`` module docstring).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree


def nearest_distances(
    source: npt.NDArray[np.floating], target: npt.NDArray[np.floating]
) -> npt.NDArray[np.float64]:
    """(N,) distance from each of ``source`` (N, 3) to its nearest point of ``target`` (M, 3)."""
    distance, _ = cKDTree(np.asarray(target, dtype=np.float64)).query(
        np.asarray(source, dtype=np.float64), k=1
    )
    return distance


def chamfer_l2(pred: npt.NDArray[np.floating], gt: npt.NDArray[np.floating]) -> float:
    """CD-L2 = mean_p min_g |p - g|^2 + mean_g min_p |g - p|^2 for clouds (N, 3) and (M, 3)."""
    return float((nearest_distances(pred, gt) ** 2).mean() + (nearest_distances(gt, pred) ** 2).mean())


@dataclass(frozen=True)
class FScore:
    """F-score at ``threshold``: precision (pred near gt), recall (gt near pred), their harmonic mean."""

    f_score: float
    precision: float
    recall: float
    threshold: float


def f_score(pred: npt.NDArray[np.floating], gt: npt.NDArray[np.floating], threshold: float) -> FScore:
    """F-score of ``pred`` (N, 3) against ``gt`` (M, 3) at distance ``threshold`` (same units)."""
    precision = float((nearest_distances(pred, gt) < threshold).mean())
    recall = float((nearest_distances(gt, pred) < threshold).mean())
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return FScore(f_score=f, precision=precision, recall=recall, threshold=threshold)
