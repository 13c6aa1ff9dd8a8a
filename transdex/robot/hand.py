"""Our generated five-finger 16-DoF hand: URDF text from a handful of dimensions (the rig's generator block).

Frames. The palm frame (the hand root, ``palm``) has its origin at the wrist, on the palm's mid-plane;
x is the palm normal out of the palmar (gripping) side, y points towards the thumb, z from the wrist
towards the fingertips. Every segment link has its origin at its proximal joint, z along the segment,
x towards its palmar side; flexion is about +y, so a positive flexion curls the segment towards +x.
Spread joints turn about -x of the finger base, so positive spread moves a finger towards the thumb's
side of its base frame; for the thumb, whose base x faces the index, that swings it out in front of the
palm (palmar abduction, the opposition motion).

Links per finger: ``<f>_knuckle`` (a small massless-like link between the spread and flexion axes),
then for the thumb ``thumb_metacarpal``, ``thumb_proximal``, ``thumb_distal`` and for the others
``<f>_proximal``, ``<f>_distal``. Each segment is a capsule plus a flat box on its palmar side: the
tactile module, whose outer face is where the rig's pads sit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from formats.rig import FINGERS, HandGenerator
from transdex.geometry.transforms import rpy_from_matrix

# The spread and flexion axes meet at the knuckle; this small link carries no shape.
KNUCKLE_MASS_KG = 0.01
KNUCKLE_INERTIA_KG_M2 = 1e-6
# The tactile module spans the segment's length except this fraction of the radius at each end,
# so a pad never reaches into the neighbouring joint.
PAD_END_MARGIN_RADII = 0.4

HAND_JOINT_NAMES = (
    "thumb_cmc_spread",
    "thumb_cmc_flex",
    "thumb_mcp_flex",
    "thumb_ip_flex",
    *(f"{finger}_{joint}" for finger in FINGERS[1:] for joint in ("mcp_spread", "mcp_flex", "pip_flex")),
)


def segment_links(finger: str) -> tuple[str, ...]:
    """The capsule links of ``finger``, proximal first (the last two carry the pad and the tip)."""
    if finger == "thumb":
        return ("thumb_metacarpal", "thumb_proximal", "thumb_distal")
    return (f"{finger}_proximal", f"{finger}_distal")


def finger_joints(finger: str) -> tuple[str, ...]:
    """The joints of ``finger`` from the palm outwards: spread, then the flexion joints."""
    return tuple(name for name in HAND_JOINT_NAMES if name.startswith(f"{finger}_"))


def pad_box(
    length_m: float, radius_m: float, generator: HandGenerator
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Size (x, y, z) and centre in the segment frame of the flat tactile module of one segment.

    It runs from the capsule axis to ``radius + pad_proud`` along x, so its outer face (x = radius +
    pad_proud) is the gripping surface.
    """
    margin = PAD_END_MARGIN_RADII * radius_m
    thickness = radius_m + generator.pad_proud_m
    size = (thickness, generator.pad_width_m, length_m - 2.0 * margin)
    centre = (thickness / 2.0, 0.0, length_m / 2.0)
    return size, centre


def _number(value: float) -> str:
    text = f"{value:.9g}"
    return "0" if text == "-0" else text


def _vector(values: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_number(float(v)) for v in values)


def _inertial(
    mass: float, centre: tuple[float, float, float], ixx: float, iyy: float, izz: float
) -> list[str]:
    return [
        "    <inertial>",
        f'      <origin xyz="{_vector(centre)}" rpy="0 0 0"/>',
        f'      <mass value="{_number(mass)}"/>',
        f'      <inertia ixx="{_number(ixx)}" ixy="0" ixz="0" iyy="{_number(iyy)}" iyz="0" izz="{_number(izz)}"/>',
        "    </inertial>",
    ]


def _shape(tag: str, geometry: str, centre: tuple[float, float, float], material: str | None) -> list[str]:
    lines = [
        f"    <{tag}>",
        f'      <origin xyz="{_vector(centre)}" rpy="0 0 0"/>',
        f"      <geometry>{geometry}</geometry>",
    ]
    if material is not None:
        lines.append(f'      <material name="{material}"/>')
    return lines + [f"    </{tag}>"]


def capsule_inertia(radius: float, length: float, density: float) -> tuple[float, float, float]:
    """Mass (kg) and the principal inertias about its centre (I_xx = I_yy across, I_zz along) of a
    solid capsule: a cylinder of ``length`` along z with hemispherical caps of ``radius``."""
    cylinder = density * math.pi * radius**2 * length
    hemisphere = density * 2.0 / 3.0 * math.pi * radius**3
    along = cylinder * radius**2 / 2.0 + 2.0 * hemisphere * 2.0 / 5.0 * radius**2
    # Each cap's centroid sits 3r/8 beyond the cylinder's end (parallel axis theorem).
    across = cylinder * (length**2 / 12.0 + radius**2 / 4.0) + 2.0 * hemisphere * (
        2.0 / 5.0 * radius**2 + length**2 / 4.0 + 3.0 * length * radius / 8.0
    )
    return cylinder + 2.0 * hemisphere, across, along


def _segment_link(name: str, length: float, radius: float, generator: HandGenerator) -> list[str]:
    mass, across, along = capsule_inertia(radius, length, generator.segment_density_kg_m3)
    centre = (0.0, 0.0, length / 2.0)
    capsule = f'<capsule radius="{_number(radius)}" length="{_number(length)}"/>'
    size, pad_centre = pad_box(length, radius, generator)
    box = f'<box size="{_vector(size)}"/>'
    return [
        f'  <link name="{name}">',
        *_inertial(mass, centre, across, across, along),
        *_shape("visual", capsule, centre, "shell"),
        *_shape("visual", box, pad_centre, "tactile"),
        *_shape("collision", capsule, centre, None),
        *_shape("collision", box, pad_centre, None),
        "  </link>",
    ]


def _palm_link(generator: HandGenerator) -> list[str]:
    thickness, width, length = (float(v) for v in generator.palm_size_m)
    mass = generator.palm_mass_kg
    centre = (0.0, 0.0, length / 2.0)
    box = f'<box size="{_vector((thickness, width, length))}"/>'
    return [
        '  <link name="palm">',
        *_inertial(
            mass,
            centre,
            mass * (width**2 + length**2) / 12.0,
            mass * (thickness**2 + length**2) / 12.0,
            mass * (thickness**2 + width**2) / 12.0,
        ),
        *_shape("visual", box, centre, "shell"),
        *_shape("collision", box, centre, None),
        "  </link>",
    ]


def _knuckle_link(name: str) -> list[str]:
    inertia = KNUCKLE_INERTIA_KG_M2
    return [
        f'  <link name="{name}">',
        *_inertial(KNUCKLE_MASS_KG, (0.0, 0.0, 0.0), inertia, inertia, inertia),
        "  </link>",
    ]


def _joint(
    name: str,
    parent: str,
    child: str,
    xyz: tuple[float, ...] | np.ndarray,
    rpy: tuple[float, ...] | np.ndarray,
    axis: tuple[float, float, float],
    limits: tuple[float, float],
    generator: HandGenerator,
) -> list[str]:
    lower, upper = limits
    return [
        f'  <joint name="{name}" type="revolute">',
        f'    <parent link="{parent}"/>',
        f'    <child link="{child}"/>',
        f'    <origin xyz="{_vector(xyz)}" rpy="{_vector(rpy)}"/>',
        f'    <axis xyz="{_vector(axis)}"/>',
        f'    <limit lower="{_number(lower)}" upper="{_number(upper)}" effort="{_number(generator.joint_effort_nm)}" '
        f'velocity="{_number(generator.joint_velocity_rad_s)}"/>',
        f'    <dynamics damping="{_number(generator.joint_damping)}" friction="0"/>',
        "  </joint>",
    ]


def hand_urdf(
    generator: HandGenerator, joint_limits: Mapping[str, tuple[float, float]], name: str = "transdex_hand"
) -> str:
    """URDF text of the generated hand; the same inputs always give the same bytes.

    ``joint_limits`` maps each of the 16 hand joint names to (lower, upper) rad (from the rig's joints).
    """
    missing = [joint for joint in HAND_JOINT_NAMES if joint not in joint_limits]
    if missing:
        raise KeyError(f"no joint limits for {missing}")
    lines = [
        '<?xml version="1.0"?>',
        f'<robot name="{name}">',
        '  <material name="shell"><color rgba="0.82 0.82 0.85 1"/></material>',
        '  <material name="tactile"><color rgba="0.15 0.15 0.18 1"/></material>',
        *_palm_link(generator),
    ]
    for finger in generator.fingers:
        joints = finger_joints(finger.finger)
        links = segment_links(finger.finger)
        knuckle = f"{finger.finger}_knuckle"
        base = finger.palm_from_base.matrix()
        lines += _knuckle_link(knuckle)
        lines += _joint(
            joints[0],
            "palm",
            knuckle,
            base[:3, 3],
            rpy_from_matrix(base[:3, :3]),
            (-1.0, 0.0, 0.0),
            joint_limits[joints[0]],
            generator,
        )
        parent, offset = knuckle, 0.0
        for joint, link, length in zip(joints[1:], links, finger.segment_lengths_m):
            lines += _segment_link(link, length, finger.radius_m, generator)
            lines += _joint(
                joint,
                parent,
                link,
                (0.0, 0.0, offset),
                (0.0, 0.0, 0.0),
                (0.0, 1.0, 0.0),
                joint_limits[joint],
                generator,
            )
            parent, offset = link, length
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
