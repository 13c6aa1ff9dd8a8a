"""The rig's robot as one model: arm URDF + mount + hand URDF, for kinematics and for pybullet."""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from formats.atomic import write_text_atomic
from formats.errors import FormatError
from formats.rig import GENERATED, PYBULLET_DATA_SCHEME, Rig
from transdex.geometry.kinematics import KinematicTree
from transdex.geometry.tactile import TaxelModel
from transdex.geometry.transforms import pose6_from_matrix, rpy_from_matrix
from transdex.robot.hand import HAND_JOINT_NAMES, hand_urdf
from transdex.robot.urdf import Geometry, Joint, UrdfModel, kinematic_tree, parse_urdf

logger = logging.getLogger(__name__)

MOUNT_JOINT = "hand_mount"


def resolve_urdf_path(reference: str, rig: Rig) -> Path:
    """Path of a rig URDF reference: ``pybullet_data:<path>`` or a path relative to the rig file."""
    if reference.startswith(PYBULLET_DATA_SCHEME):
        import pybullet_data  # only the data path; no physics

        return Path(pybullet_data.getDataPath()) / reference[len(PYBULLET_DATA_SCHEME) :]
    return (rig.source_path.parent / reference).resolve()


def _read_urdf(reference: str, rig: Rig, field: str) -> tuple[str, Path]:
    path = resolve_urdf_path(reference, rig)
    try:
        return path.read_text(encoding="utf-8"), path
    except OSError as error:
        raise FormatError(
            rig.source_path, field, f"{reference!r} cannot be read ({error.strerror})", "a URDF file"
        ) from None


def _absolute_meshes(root: ET.Element, folder: Path) -> None:
    for mesh in root.iter("mesh"):
        filename = mesh.get("filename")
        if filename and not filename.startswith("package://") and not Path(filename).is_absolute():
            mesh.set("filename", str((folder / filename).resolve()))


@dataclass(frozen=True)
class RobotModel:
    """Arm and hand of a rig as one kinematic tree rooted at the arm base link.

    Joint vectors q are (F, 23) in the rig's joint order, rad; poses are in the arm base frame, float64.
    """

    rig: Rig
    tree: KinematicTree
    arm_urdf: str
    arm_path: Path
    hand_urdf: str
    hand_path: Path | None
    geometries: dict[str, tuple[Geometry, ...]]
    taxel_model: TaxelModel

    @classmethod
    def from_rig(cls, rig: Rig) -> RobotModel:
        """Parse the arm URDF and the hand URDF (generated in memory when ``hand.urdf: generated``)."""
        arm_text, arm_path = _read_urdf(rig.arm.urdf, rig, "arm.urdf")
        arm = parse_urdf(arm_text, arm_path)
        if rig.hand.urdf == GENERATED:
            limits = {name: (lo, hi) for name, lo, hi in rig.joints}
            missing = [name for name in HAND_JOINT_NAMES if name not in limits]
            if missing:
                raise FormatError(
                    rig.source_path,
                    "joints",
                    f"generated hand joint {missing[0]!r} missing",
                    "all 16 generated hand joints in joints",
                )
            hand_text, hand_path = hand_urdf(rig.hand.generator, limits), None
            hand = parse_urdf(hand_text, rig.source_path.with_name("generated-hand.urdf"))
        else:
            hand_text, hand_path = _read_urdf(rig.hand.urdf, rig, "hand.urdf")
            hand = parse_urdf(hand_text, hand_path)
        tree = _combined_tree(rig, arm, hand)
        geometries = {link.name: link.collisions for model in (arm, hand) for link in model.links}
        for field, link in (
            [("ee_link", rig.ee_link)]
            + [(f"cameras.{i}.parent", c.parent) for i, c in enumerate(rig.cameras) if c.parent != "base"]
            + [(f"tactile.pads.{i}.link", p.link) for i, p in enumerate(rig.tactile.pads)]
        ):
            if link not in tree.link_names:
                raise FormatError(
                    rig.source_path, field, f"link {link!r} is in neither URDF", "a link of the arm or hand"
                )
        taxel_model = TaxelModel.from_layout(rig.tactile, tree.link_names)
        logger.info("robot model %s: %d links, %d joints", rig.name, len(tree.link_names), tree.dof)
        return cls(rig, tree, arm_text, arm_path, hand_text, hand_path, geometries, taxel_model)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Every link of arm and hand, in tree order (arm base first)."""
        return self.tree.link_names

    def link_poses(self, q: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Base-frame poses (F, L, 4, 4) of every link (URDF link frames) for q (F, 23) rad."""
        return self.tree.link_poses(q)

    def link_pose(self, q: npt.ArrayLike, name: str) -> npt.NDArray[np.float64]:
        """Base-frame pose (F, 4, 4) of link ``name`` for q (F, 23) rad."""
        return self.link_poses(q)[:, self.tree.link_index(name)]

    def ee_pose6(self, q: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """6-D EE poses (F, 6): ee_link position (m) + rotation vector of R_ref^T R (rad), base frame."""
        return pose6_from_matrix(self.link_pose(q, self.rig.ee_link), self.rig.ee_reference)

    def taxels(self, q: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Taxel positions (F, 660, 3) m and unit outward normals (F, 660, 3), base frame."""
        return self.taxel_model.taxels(self.link_poses(q))

    def link_geometries(self) -> dict[str, tuple[Geometry, ...]]:
        """Collision shapes of each link, keyed by link name (mesh shapes keep their file names)."""
        return dict(self.geometries)

    def combined_urdf(self) -> str:
        """One URDF text: the arm (mesh paths absolute), a fixed mount joint and the hand."""
        arm = ET.fromstring(self.arm_urdf)
        _absolute_meshes(arm, self.arm_path.parent)
        hand = ET.fromstring(self.hand_urdf)
        if self.hand_path is not None:
            _absolute_meshes(hand, self.hand_path.parent)
        arm.set("name", self.rig.name)
        known = {m.get("name") for m in arm.findall("material")}
        for element in hand:
            if element.tag == "material" and element.get("name") in known:
                continue
            arm.append(element)
        mount = self.rig.hand.arm_tip_from_hand.matrix()
        joint = ET.SubElement(arm, "joint", {"name": MOUNT_JOINT, "type": "fixed"})
        ET.SubElement(joint, "parent", {"link": self.rig.arm.tip_link})
        ET.SubElement(joint, "child", {"link": self.rig.hand.root_link})
        ET.SubElement(
            joint,
            "origin",
            {
                "xyz": " ".join(f"{v:.9g}" for v in mount[:3, 3]),
                "rpy": " ".join(f"{v:.9g}" for v in rpy_from_matrix(mount[:3, :3])),
            },
        )
        ET.indent(arm, space="  ")
        return '<?xml version="1.0"?>\n' + ET.tostring(arm, encoding="unicode") + "\n"

    def write_combined_urdf(self, out_dir: str | Path) -> Path:
        """Write ``<out_dir>/<rig name>.urdf`` atomically (same rig, same bytes) and return its path."""
        path = Path(out_dir) / f"{self.rig.name}.urdf"
        write_text_atomic(path, self.combined_urdf())
        return path


def _combined_tree(rig: Rig, arm: UrdfModel, hand: UrdfModel) -> KinematicTree:
    source = rig.source_path
    if rig.arm.base_link != arm.root:
        raise FormatError(
            source,
            "arm.base_link",
            f"{rig.arm.base_link!r} is not the arm URDF's root {arm.root!r}",
            "the root link",
        )
    if rig.hand.root_link != hand.root:
        raise FormatError(
            source,
            "hand.root_link",
            f"{rig.hand.root_link!r} is not the hand URDF's root {hand.root!r}",
            "the root link",
        )
    arm_links = {link.name for link in arm.links}
    if rig.arm.tip_link not in arm_links:
        raise FormatError(
            source, "arm.tip_link", f"{rig.arm.tip_link!r} is not a link of the arm URDF", "an arm link"
        )
    clash = sorted(arm_links & {link.name for link in hand.links})
    if clash:
        raise FormatError(
            source, "hand.urdf", f"link {clash[0]!r} is in both arm and hand", "distinct link names"
        )
    mount = Joint(
        MOUNT_JOINT,
        "fixed",
        rig.arm.tip_link,
        hand.root,
        rig.hand.arm_tip_from_hand.matrix(),
        np.array([1.0, 0.0, 0.0]),
        -np.inf,
        np.inf,
    )
    joints = arm.joints + (mount,) + hand.joints
    movable = {j.name: j for j in joints if j.kind != "fixed"}
    for i, name in enumerate(rig.joint_names):
        if name not in movable:
            raise FormatError(
                source,
                f"joints.{i}.name",
                f"{name!r} is not a movable joint of the arm or hand URDF",
                "a revolute or prismatic joint name",
            )
    unused = [name for name in movable if name not in rig.joint_names]
    if unused:
        raise FormatError(
            source, "joints", f"URDF joint {unused[0]!r} is not listed", "every movable URDF joint in joints"
        )
    return kinematic_tree(arm.root, joints, rig.joint_names)
