"""PaXini-like tactile sensor model: pybullet contacts on the pads -> per-taxel 3-axis forces.

Each contact on a link that carries a pad is expressed in the pad frame; contacts near the pad's
surface spread their force over nearby taxels with a Gaussian kernel (an elastomer skin spreads a
point load over a few millimetres), then sensor noise and saturation are applied at the ranges of
the PaXini arrays (docs/sources.md: Fx, Fy in [-15, 15] N, Fz in [0, 25] N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class TactileNoiseConfig:
    """Parameters of the taxel model; forces in newtons, lengths in metres."""

    spread_sigma_m: float = 0.002  # point-load spread through the skin, ~one taxel pitch (2.5 mm)
    max_surface_distance_m: float = 0.006  # contacts farther than this from the pad plane are not sensed
    noise_std_n: float = 0.02  # per-taxel Gaussian noise, the order of a PaXini's resolution
    deadband_n: float = 0.03  # readings below this are reported as zero, as a driver's threshold does
    force_min_n: tuple[float, float, float] = (-15.0, -15.0, 0.0)  # docs/sources.md, PaXini ranges
    force_max_n: tuple[float, float, float] = (15.0, 15.0, 25.0)


@dataclass(frozen=True)
class Contact:
    """One contact point on the robot, in the base frame.

    ``force_on_robot_n`` is the total force the object exerts on the robot link at that point
    (normal + friction), in newtons.
    """

    link_index: int
    position: npt.NDArray[np.float64]  # (3,)
    force_on_robot_n: npt.NDArray[np.float64]  # (3,)


def contacts_from_pybullet(points: list[tuple], robot_body: int) -> list[Contact]:
    """Convert ``getContactPoints`` tuples (robot as body A or B) into Contacts on the robot."""
    contacts = []
    for point in points:
        body_a, body_b, link_a, link_b = point[1], point[2], point[3], point[4]
        normal_on_b = np.asarray(point[7], dtype=np.float64)  # points from B towards A
        force = point[9] * normal_on_b
        force = force + point[10] * np.asarray(point[11]) + point[12] * np.asarray(point[13])
        if body_a == robot_body:
            contacts.append(Contact(link_a, np.asarray(point[5], dtype=np.float64), force))
        elif body_b == robot_body:
            contacts.append(Contact(link_b, np.asarray(point[6], dtype=np.float64), -force))
    return contacts


def taxel_forces(
    contacts: list[Contact],
    taxel_link: npt.NDArray[np.int64],
    taxel_positions: npt.NDArray[np.float64],
    taxel_frames: npt.NDArray[np.float64],
    config: TactileNoiseConfig,
    rng: np.random.Generator,
) -> npt.NDArray[np.float32]:
    """Forces (T, 3) [Fx, Fy, Fz] per taxel, in each pad's frame (Fz: pressing is positive).

    taxel_link: (T,) pybullet link index of the pad each taxel belongs to.
    taxel_positions: (T, 3) base frame. taxel_frames: (T, 3, 3) rotation base_from_pad per taxel
    (columns: pad x, pad y, pad normal pointing out of the finger).
    """
    num_taxels = len(taxel_link)
    forces = np.zeros((num_taxels, 3), dtype=np.float64)
    for contact in contacts:
        on_link = np.flatnonzero(taxel_link == contact.link_index)
        if on_link.size == 0:
            continue
        offsets = contact.position[None, :] - taxel_positions[on_link]  # (t, 3)
        normals = taxel_frames[on_link, :, 2]
        height = np.abs(np.einsum("ij,ij->i", offsets, normals))
        planar = offsets - (offsets * normals).sum(axis=1, keepdims=True) * normals
        near = height < config.max_surface_distance_m
        if not near.any():
            continue
        weights = np.exp(-0.5 * (planar**2).sum(axis=1) / config.spread_sigma_m**2) * near
        total = weights.sum()
        if total < 1e-9:
            continue
        weights /= total
        # Pressing pushes into the finger (against the outward normal): Fz = -F . n is positive.
        local = np.einsum("tji,j->ti", taxel_frames[on_link], contact.force_on_robot_n)
        local[:, 2] *= -1.0
        forces[on_link] += weights[:, None] * local
    forces += rng.normal(0.0, config.noise_std_n, size=forces.shape)
    forces[np.abs(forces) < config.deadband_n] = 0.0
    forces = np.clip(forces, config.force_min_n, config.force_max_n)
    return forces.astype(np.float32)
