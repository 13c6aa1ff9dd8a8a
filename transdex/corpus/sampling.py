"""Area-weighted, exact-count surface sampling of the posed hand links and of the posed glass.

Every draw goes through an explicit ``np.random.Generator``: a triangle is picked with probability
proportional to its area (inverse CDF of the cumulative areas), then a point uniformly inside it
(folded barycentric coordinates). This is ``trimesh.sample.sample_surface`` written against our own
generator, so the bytes depend on the generator only, not on trimesh's version.

The hand's collision shapes never change, so they are sampled once, densely, in their link frames
(``LinkSurfacePool``); a grasp then draws a subset of that pool without replacement and moves it
with the link poses. A subset of a uniform sample is itself uniform, and it costs one index draw
and one batched transform instead of meshing and sampling 27 shapes per grasp.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh

from transdex.robot.urdf import Geometry, Link

FloatArray = npt.NDArray[np.float64]

# Sections of the capsule / cylinder meshes: facets within 0.1 mm of a 1 cm radius.
PRIMITIVE_SECTIONS = 32


@dataclass(frozen=True)
class SurfaceMesh:
    """A triangle mesh ready for sampling: vertices (V, 3) m, faces (F, 3), cumulative face areas (F,)."""

    vertices: FloatArray
    faces: npt.NDArray[np.int64]
    cumulative_area: FloatArray

    @classmethod
    def from_trimesh(cls, mesh: trimesh.Trimesh) -> SurfaceMesh:
        """Copy the arrays of ``mesh`` and precompute its cumulative areas."""
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        return cls(vertices, faces, np.cumsum(triangle_areas(vertices, faces)))

    @property
    def area(self) -> float:
        """Total surface area (m^2)."""
        return float(self.cumulative_area[-1])

    def sample(self, count: int, rng: np.random.Generator) -> tuple[FloatArray, npt.NDArray[np.int64]]:
        """``count`` points (count, 3) uniform on the surface, mesh frame, and their face indices (count,)."""
        return sample_triangles(self.vertices, self.faces, self.cumulative_area, count, rng)


def triangle_areas(vertices: FloatArray, faces: npt.NDArray[np.int64]) -> FloatArray:
    """Area (F,) m^2 of each triangle."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_triangles(
    vertices: FloatArray,
    faces: npt.NDArray[np.int64],
    cumulative_area: FloatArray,
    count: int,
    rng: np.random.Generator,
) -> tuple[FloatArray, npt.NDArray[np.int64]]:
    """Exactly ``count`` area-weighted uniform surface points (count, 3) and their faces (count,)."""
    face = np.searchsorted(cumulative_area, rng.uniform(0.0, cumulative_area[-1], count), side="right")
    face = np.minimum(face, len(faces) - 1)
    u, v = rng.uniform(size=(2, count))
    # Fold the unit square onto the triangle so (u, v) stays uniform over it.
    fold = u + v > 1.0
    u, v = np.where(fold, 1.0 - u, u), np.where(fold, 1.0 - v, v)
    a, b, c = (vertices[faces[face, i]] for i in range(3))
    return a + u[:, None] * (b - a) + v[:, None] * (c - a), face.astype(np.int64)


def primitive_mesh(geometry: Geometry) -> trimesh.Trimesh:
    """Triangle mesh of one URDF collision primitive (box, cylinder, capsule, sphere), link frame."""
    if geometry.kind == "box":
        mesh = trimesh.creation.box(extents=geometry.size)
    elif geometry.kind == "cylinder":
        mesh = trimesh.creation.cylinder(
            radius=geometry.size[0], height=geometry.size[1], sections=PRIMITIVE_SECTIONS
        )
    elif geometry.kind == "capsule":
        # URDF and trimesh agree: length is the straight part, the caps add a radius at each end.
        mesh = trimesh.creation.capsule(
            height=geometry.size[1], radius=geometry.size[0], count=[PRIMITIVE_SECTIONS, PRIMITIVE_SECTIONS]
        )
    elif geometry.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=geometry.size[0])
    else:
        raise ValueError(f"cannot mesh a {geometry.kind!r} collision shape")
    mesh.apply_transform(geometry.link_from_geometry)
    return mesh


@dataclass(frozen=True)
class LinkSurfacePool:
    """Dense uniform samples of a set of links' collision surfaces, each point in its own link frame.

    ``points`` (P, 3) m in the frame of link ``link_index`` (P,), an index into ``link_names``.
    Overlapping primitives (a finger's capsule and its pad box) are sampled over their whole
    surfaces, as the paper samples each part of the hand.
    """

    link_names: tuple[str, ...]
    points: FloatArray
    link_index: npt.NDArray[np.int64]

    @classmethod
    def build(cls, links: Sequence[Link], count: int, rng: np.random.Generator) -> LinkSurfacePool:
        """Sample ``count`` points over all collision shapes of ``links``, area-weighted across links."""
        meshes, owners = [], []
        for index, link in enumerate(links):
            for geometry in link.collisions:
                meshes.append(primitive_mesh(geometry))
                owners.append(np.full(len(meshes[-1].faces), index, dtype=np.int64))
        combined = SurfaceMesh.from_trimesh(trimesh.util.concatenate(meshes))
        points, face = combined.sample(count, rng)
        return cls(tuple(link.name for link in links), points, np.concatenate(owners)[face])

    def sample(self, frame_from_links: FloatArray, count: int, rng: np.random.Generator) -> FloatArray:
        """``count`` points (count, 3) drawn without replacement, moved by ``frame_from_links`` (L, 4, 4)."""
        if count > len(self.points):
            raise ValueError(f"{count} points asked from a pool of {len(self.points)}")
        chosen = rng.choice(len(self.points), size=count, replace=False)
        return transform_by_link(frame_from_links, self.link_index[chosen], self.points[chosen])


def transform_by_link(
    frame_from_links: FloatArray, link_index: npt.NDArray[np.int64], points: FloatArray
) -> FloatArray:
    """Points (P, 3) given in the frames of their links -> the common frame, with poses (L, 4, 4)."""
    poses = frame_from_links[link_index]  # (P, 4, 4)
    return np.einsum("pij,pj->pi", poses[:, :3, :3], points) + poses[:, :3, 3]
