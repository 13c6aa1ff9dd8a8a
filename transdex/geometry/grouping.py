"""Batched torch grouping of a cloud into patches: FPS centres, then the KNN points of each centre.

Paper, Method, "Grouping and Random Masking": c centres by farthest point sampling, each centre's
k nearest neighbours form a patch. Pure torch (no CUDA extension), batched over clouds, so it runs on
CPU and GPU alike and inside the exported encoder. ``transdex.geometry.fps`` is the numpy FPS for
single large clouds (fpsample); this one loops over the c centres (c = 32-64 here), each step a
vectorised distance update over the whole batch.
"""

from __future__ import annotations

import torch


def batched_farthest_point_sample(points: torch.Tensor, n: int) -> torch.Tensor:
    """Indices (B, n) long of FPS on each cloud of ``points`` (B, N, 3), seeded at point 0.

    Deterministic: the seed is the first point of each cloud (the loader already subsamples with a
    random FPS seed), every next index is the point farthest from those chosen (first on ties).
    """
    batch, num_points, _ = points.shape
    if not 1 <= n <= num_points:
        raise ValueError(f"batched_farthest_point_sample: n={n}, expected 1 <= n <= N={num_points}")
    indices = torch.zeros(batch, n, dtype=torch.long, device=points.device)
    nearest = torch.full((batch, num_points), float("inf"), dtype=points.dtype, device=points.device)
    rows = torch.arange(batch, device=points.device)
    current = torch.zeros(batch, dtype=torch.long, device=points.device)
    for i in range(n):
        indices[:, i] = current
        chosen = points[rows, current].unsqueeze(1)  # (B, 1, 3)
        nearest = torch.minimum(nearest, ((points - chosen) ** 2).sum(-1))
        current = nearest.argmax(dim=1)
    return indices


def knn_indices(points: torch.Tensor, centers: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, G, k) long of the k points of ``points`` (B, N, 3) nearest each of ``centers`` (B, G, 3), nearest first."""
    # Squared distances by expansion: exact enough for ranking and 3x cheaper than cdist's sqrt path.
    d2 = (
        (centers**2).sum(-1, keepdim=True)
        - 2 * centers @ points.transpose(1, 2)
        + (points**2).sum(-1).unsqueeze(1)
    )
    return d2.topk(k, dim=-1, largest=False, sorted=True).indices


def gather_points(points: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """``points`` (B, N, C) gathered at ``indices`` (B, *S) -> (B, *S, C)."""
    batch = points.shape[0]
    flat = indices.reshape(batch, -1)  # (B, prod S)
    picked = torch.gather(points, 1, flat.unsqueeze(-1).expand(-1, -1, points.shape[-1]))
    return picked.reshape(*indices.shape, points.shape[-1])


def group_patches(
    points: torch.Tensor, num_groups: int, group_size: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Split clouds into centred patches.

    Args:
        points: (B, N, 3) clouds (the network's frame: unit sphere).
        num_groups: c, the number of FPS centres.
        group_size: k, the points per patch (the centre itself is its own nearest neighbour).

    Returns:
        patches (B, c, k, 3), each patch's points minus its centre; centers (B, c, 3).
    """
    if group_size > points.shape[1]:
        raise ValueError(f"group_patches: group_size={group_size} > N={points.shape[1]} points")
    centers = gather_points(points, batched_farthest_point_sample(points, num_groups))  # (B, c, 3)
    neighbours = gather_points(points, knn_indices(points, centers, group_size))  # (B, c, k, 3)
    return neighbours - centers.unsqueeze(2), centers
