"""Tests of transdex/geometry/grouping.py against brute-force numpy."""

import numpy as np
import torch

from transdex.geometry.grouping import batched_farthest_point_sample, group_patches, knn_indices


def _numpy_fps(points: np.ndarray, n: int) -> list[int]:
    chosen, nearest = [0], np.full(len(points), np.inf)
    for _ in range(n - 1):
        nearest = np.minimum(nearest, ((points - points[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(nearest.argmax()))
    return chosen


def test_fps_matches_brute_force_per_cloud():
    points = torch.from_numpy(np.random.default_rng(0).random((3, 300, 3)))
    indices = batched_farthest_point_sample(points, 20)
    for b in range(3):
        assert indices[b].tolist() == _numpy_fps(points[b].numpy(), 20)


def test_knn_matches_brute_force_and_patches_are_centred():
    rng = np.random.default_rng(1)
    points = torch.from_numpy(rng.random((2, 200, 3)).astype(np.float32))
    patches, centers = group_patches(points, num_groups=10, group_size=8)
    assert patches.shape == (2, 10, 8, 3) and centers.shape == (2, 10, 3)
    for b in range(2):
        d = ((points[b, None, :, :] - centers[b, :, None, :]) ** 2).sum(-1).numpy()  # (G, N)
        expected = np.sort(d, axis=1)[:, :8]
        got = np.sort((patches[b] ** 2).sum(-1).numpy(), axis=1)
        np.testing.assert_allclose(got, expected, atol=1e-6)
    # The centre is its own nearest neighbour: first point of every patch is at the origin.
    np.testing.assert_allclose(patches[:, :, 0].numpy(), 0.0, atol=1e-6)


def test_knn_indices_are_sorted_nearest_first():
    points = torch.tensor([[[0.0, 0, 0], [3, 0, 0], [1, 0, 0], [2, 0, 0]]])
    assert knn_indices(points, torch.tensor([[[0.1, 0, 0]]]), 3).tolist() == [[[0, 2, 3]]]
