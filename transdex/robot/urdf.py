"""URDF text -> typed links and joints (the subset TransDex uses: kinematics and collision shapes)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from formats.errors import FormatError
from transdex.geometry.kinematics import FIXED, PRISMATIC, REVOLUTE, KinematicTree
from transdex.geometry.transforms import matrix_from_rpy

JOINT_KINDS = ("revolute", "continuous", "prismatic", "fixed")
GEOMETRY_KINDS = ("box", "cylinder", "capsule", "sphere", "mesh")


@dataclass(frozen=True)
class Geometry:
    """One collision shape of a link.

    ``size`` by kind: box (x, y, z) m; cylinder and capsule (radius, length) m, length of the straight
    part along the shape's z; sphere (radius,) m; mesh (scale x, y, z). ``link_from_geometry`` (4, 4).
    """

    kind: str
    size: tuple[float, ...]
    link_from_geometry: npt.NDArray[np.float64]
    mesh_filename: str | None = None


@dataclass(frozen=True)
class Link:
    """A URDF link: its name and collision shapes (inertia is left to the physics engine)."""

    name: str
    collisions: tuple[Geometry, ...]


@dataclass(frozen=True)
class Joint:
    """A URDF joint. ``parent_from_joint`` (4, 4) is the joint frame in the parent link frame at q = 0;
    ``axis`` (3,) is a unit vector in the joint frame; limits in rad (or m for prismatic)."""

    name: str
    kind: str
    parent: str
    child: str
    parent_from_joint: npt.NDArray[np.float64]
    axis: npt.NDArray[np.float64]
    lower: float
    upper: float


@dataclass(frozen=True)
class UrdfModel:
    """A parsed URDF: links, joints, and the one root link that is no joint's child."""

    name: str
    root: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]

    def link(self, name: str) -> Link:
        """The link called ``name`` (KeyError if absent)."""
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)


def _floats(
    text: str | None, count: int, default: tuple[float, ...], source: Path, field: str
) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) != count or not all(np.isfinite(values)):
        raise FormatError(source, field, f"{text!r} is not {count} finite numbers", f"{count} numbers")
    return values


def _origin(element: ET.Element | None, source: Path, field: str) -> npt.NDArray[np.float64]:
    matrix = np.eye(4)
    if element is None:
        return matrix
    xyz = _floats(element.get("xyz"), 3, (0.0, 0.0, 0.0), source, f"{field} origin xyz")
    rpy = _floats(element.get("rpy"), 3, (0.0, 0.0, 0.0), source, f"{field} origin rpy")
    matrix[:3, :3] = matrix_from_rpy(rpy)
    matrix[:3, 3] = xyz
    return matrix


def _geometry(element: ET.Element, source: Path, field: str) -> Geometry | None:
    origin = _origin(element.find("origin"), source, field)
    shape = element.find("geometry")
    child = None if shape is None or len(shape) == 0 else shape[0]
    if child is None or child.tag not in GEOMETRY_KINDS:
        return None

    def number(key: str) -> float:
        return _floats(child.get(key), 1, (0.0,), source, f"{field} {child.tag} {key}")[0]

    if child.tag == "box":
        size = _floats(child.get("size"), 3, (0.0, 0.0, 0.0), source, f"{field} box size")
    elif child.tag in ("cylinder", "capsule"):
        size = (number("radius"), number("length"))
    elif child.tag == "sphere":
        size = (number("radius"),)
    else:
        size = _floats(child.get("scale"), 3, (1.0, 1.0, 1.0), source, f"{field} mesh scale")
    return Geometry(child.tag, size, origin, child.get("filename") if child.tag == "mesh" else None)


def parse_urdf(text: str, source: str | Path) -> UrdfModel:
    """Parse URDF ``text`` (read from ``source``, named in errors) into links and joints."""
    source = Path(source)
    try:
        robot = ET.fromstring(text)
    except ET.ParseError as error:
        raise FormatError(source, None, f"not well-formed XML ({error})", "a URDF document") from None
    if robot.tag != "robot":
        raise FormatError(source, None, f"root element <{robot.tag}>", "<robot>")
    links = []
    for element in robot.findall("link"):
        name = element.get("name")
        if not name:
            raise FormatError(source, "link", "a link without a name", "name attribute")
        shapes = (_geometry(c, source, f"link {name!r} collision") for c in element.findall("collision"))
        links.append(Link(name, tuple(s for s in shapes if s is not None)))
    link_names = {link.name for link in links}
    joints = []
    for element in robot.findall("joint"):
        name = element.get("name", "")
        kind = element.get("type", "")
        field = f"joint {name!r}"
        if kind not in JOINT_KINDS:
            raise FormatError(source, field, f"type {kind!r}", " or ".join(JOINT_KINDS))
        parent_element, child_element = element.find("parent"), element.find("child")
        parent = "" if parent_element is None else parent_element.get("link", "")
        child = "" if child_element is None else child_element.get("link", "")
        for role, link in (("parent", parent), ("child", child)):
            if link not in link_names:
                raise FormatError(
                    source, field, f"{role} link {link!r} is not defined", "a <link> of this URDF"
                )
        axis_element = element.find("axis")
        axis_text = None if axis_element is None else axis_element.get("xyz")
        axis = np.array(_floats(axis_text, 3, (1.0, 0.0, 0.0), source, f"{field} axis"))
        if kind != "fixed" and np.linalg.norm(axis) < 1e-9:
            raise FormatError(source, f"{field} axis", "zero axis", "a non-zero vector")
        axis = axis / max(np.linalg.norm(axis), 1e-12)
        limit = element.find("limit")
        lower, upper = -np.inf, np.inf
        if kind in ("revolute", "prismatic"):
            if limit is None:
                raise FormatError(source, field, "no <limit>", "lower and upper limits")
            lower = _floats(limit.get("lower"), 1, (0.0,), source, f"{field} limit lower")[0]
            upper = _floats(limit.get("upper"), 1, (0.0,), source, f"{field} limit upper")[0]
        origin = _origin(element.find("origin"), source, field)
        joints.append(Joint(name, kind, parent, child, origin, axis, lower, upper))
    children = {joint.child for joint in joints}
    roots = [link.name for link in links if link.name not in children]
    if len(roots) != 1:
        raise FormatError(
            source, None, f"{len(roots)} root links {roots}", "exactly one link that is no joint's child"
        )
    return UrdfModel(robot.get("name", source.stem), roots[0], tuple(links), tuple(joints))


_KINDS = {"fixed": FIXED, "revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}


def kinematic_tree(root: str, joints: Sequence[Joint], joint_names: Sequence[str]) -> KinematicTree:
    """The tree below ``root`` over URDF ``joints``, with q in the order of ``joint_names``.

    Links are visited depth-first in file order, so indices are deterministic and every parent precedes
    its children. Every movable joint must be in ``joint_names`` (callers check and report that).
    """
    by_parent: dict[str, list[Joint]] = {}
    for joint in joints:
        by_parent.setdefault(joint.parent, []).append(joint)
    order, incoming = [root], [None]
    stack = list(reversed(by_parent.get(root, [])))
    while stack:
        joint = stack.pop()
        order.append(joint.child)
        incoming.append(joint)
        stack.extend(reversed(by_parent.get(joint.child, [])))
    count = len(order)
    parent = np.zeros(count, dtype=np.int64)
    parent_from_joint = np.tile(np.eye(4), (count, 1, 1))
    axis = np.zeros((count, 3))
    kind = np.zeros(count, dtype=np.int64)
    q_index = np.full(count, -1, dtype=np.int64)
    for i, joint in enumerate(incoming[1:], start=1):
        parent[i] = order.index(joint.parent)
        parent_from_joint[i] = joint.parent_from_joint
        axis[i] = joint.axis
        kind[i] = _KINDS[joint.kind]
        if joint.kind != "fixed":
            q_index[i] = list(joint_names).index(joint.name)
    return KinematicTree(tuple(order), parent, parent_from_joint, axis, kind, q_index, len(joint_names))
