"""Taxel geometry and the force image: where each of the 660 taxels is, and forces (F, 660, 3) <->
the (F, 22, 30, 3) image the tactile CNN reads (Fx, Fy, Fz channels, N).

Taxel order is the rig's pad order, each pad row-major. Taxel (r, c) of a pad sits at pad-frame
((r - (rows-1)/2) pitch, (c - (cols-1)/2) pitch, 0) with normal +z (out of the gripping surface), and
fills image pixel (image_row + r, image_col + c).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from formats.rig import PadSpec, TactileLayout

FORCE_CHANNELS = 3  # Fx, Fy tangential along pad x, y; Fz normal, pressing positive


def pad_taxels(pad: PadSpec) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Link-frame taxel positions (rows*cols, 3) m and unit normals (rows*cols, 3), row-major."""
    r, c = np.meshgrid(np.arange(pad.rows), np.arange(pad.cols), indexing="ij")
    local = np.stack(
        [
            (r.ravel() - (pad.rows - 1) / 2.0) * pad.pitch_m,
            (c.ravel() - (pad.cols - 1) / 2.0) * pad.pitch_m,
            np.zeros(r.size),
        ],
        axis=-1,
    )
    link_from_pad = pad.link_from_pad.matrix()
    positions = local @ link_from_pad[:3, :3].T + link_from_pad[:3, 3]
    normals = np.tile(link_from_pad[:3, 2], (r.size, 1))
    return positions, normals


@dataclass(frozen=True)
class TaxelModel:
    """Every taxel as (link index, link-frame position, link-frame normal), arrays over the 660 taxels."""

    link_index: npt.NDArray[np.int64]  # (N,) index into the kinematic tree's links
    positions: npt.NDArray[np.float64]  # (N, 3) m, link frame
    normals: npt.NDArray[np.float64]  # (N, 3) unit, link frame

    @classmethod
    def from_layout(cls, layout: TactileLayout, link_names: tuple[str, ...]) -> TaxelModel:
        """Place the layout's pads on the links named in ``link_names`` (the tree order)."""
        indices, positions, normals = [], [], []
        for pad in layout.pads:
            p, n = pad_taxels(pad)
            indices.append(np.full(len(p), link_names.index(pad.link), dtype=np.int64))
            positions.append(p)
            normals.append(n)
        return cls(np.concatenate(indices), np.concatenate(positions), np.concatenate(normals))

    def taxels(self, link_poses: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Base-frame taxel positions (F, N, 3) m and normals (F, N, 3) from link poses (F, L, 4, 4)."""
        poses = np.asarray(link_poses, dtype=np.float64)
        positions = np.empty((poses.shape[0], len(self.link_index), 3))
        normals = np.empty_like(positions)
        # Taxels of one pad are contiguous and share a link: one (F, 3, 3) rotation per run, not per taxel.
        starts = np.flatnonzero(np.diff(self.link_index, prepend=-1))
        for start, stop in zip(starts, [*starts[1:], len(self.link_index)]):
            pose = poses[:, self.link_index[start]]  # (F, 4, 4)
            rotation_t = np.swapaxes(pose[:, :3, :3], -1, -2)
            positions[:, start:stop] = self.positions[start:stop] @ rotation_t + pose[:, None, :3, 3]
            normals[:, start:stop] = self.normals[start:stop] @ rotation_t
        return positions, normals


def image_indices(layout: TactileLayout) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Image row and column (N,) of each taxel, in taxel order."""
    rows, cols = [], []
    for pad in layout.pads:
        r, c = np.meshgrid(np.arange(pad.rows), np.arange(pad.cols), indexing="ij")
        rows.append(pad.image_row + r.ravel())
        cols.append(pad.image_col + c.ravel())
    return np.concatenate(rows), np.concatenate(cols)


def forces_to_image(forces: npt.ArrayLike, layout: TactileLayout) -> npt.NDArray[np.floating]:
    """Force images (F, 22, 30, 3) N, in the dtype of ``forces`` (F, 660, 3) N; pixels no pad covers stay 0."""
    forces = np.asarray(forces)
    if forces.ndim != 3 or forces.shape[1:] != (layout.taxel_count, FORCE_CHANNELS):
        raise ValueError(
            f"forces have shape {forces.shape}, expected (F, {layout.taxel_count}, {FORCE_CHANNELS})"
        )
    rows, cols = image_indices(layout)
    image = np.zeros((forces.shape[0], *layout.image_shape, FORCE_CHANNELS), dtype=forces.dtype)
    image[:, rows, cols] = forces
    return image


def image_to_forces(image: npt.ArrayLike, layout: TactileLayout) -> npt.NDArray[np.floating]:
    """Taxel forces (F, 660, 3) N from force images (F, 22, 30, 3): the exact inverse of forces_to_image."""
    image = np.asarray(image)
    if image.ndim != 4 or image.shape[1:] != (*layout.image_shape, FORCE_CHANNELS):
        raise ValueError(
            f"image has shape {image.shape}, expected (F, {layout.image_shape[0]}, "
            f"{layout.image_shape[1]}, {FORCE_CHANNELS})"
        )
    rows, cols = image_indices(layout)
    return image[:, rows, cols]
