"""Rig profiles: one YAML file describing a robot setup (arm, hand, joints, tactile pads, cameras,
glove and mocap calibration), validated against ``schemas/rig.schema.json`` and read into a typed Rig.

Example::

    from formats.rig import load_default_rig
    rig = load_default_rig()
    rig.joint_names[:2]  # ('lbr_iiwa_joint_1', 'lbr_iiwa_joint_2')

Frames, units and the meaning of every field are in docs/rig.md.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml

from formats.camera import CameraIntrinsics
from formats.decoding import read_utf8
from formats.errors import FormatError
from formats.schema import validate

FloatArray = npt.NDArray[np.float64]

ARM_JOINT_COUNT = 7
HAND_JOINT_COUNT = 16
JOINT_COUNT = ARM_JOINT_COUNT + HAND_JOINT_COUNT  # q in R^23 (paper, Sec. III-B)
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
FORCE_IMAGE_ROWS = 22  # authors' layout: rows 0-11 fingertips (12x6), rows 12-21 finger pads (10x6)
FORCE_IMAGE_COLS = 30  # 5 fingers x 6 columns
TAXEL_COUNT = 660  # 5 x (12 x 6 + 10 x 6)
GENERATED = "generated"
PYBULLET_DATA_SCHEME = "pybullet_data:"  # resolved by transdex.robot, which may import pybullet
QUATERNION_NORM_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Pose:
    """A rigid pose ``parent_from_child``: position (3,) m and unit quaternion (4,) xyzw."""

    xyz: FloatArray
    quat_xyzw: FloatArray

    def matrix(self) -> FloatArray:
        """The (4, 4) homogeneous matrix mapping child-frame points to the parent frame."""
        x, y, z, w = self.quat_xyzw / np.linalg.norm(self.quat_xyzw)
        out = np.eye(4)
        out[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        out[:3, 3] = self.xyz
        return out


@dataclass(frozen=True)
class ArmSpec:
    """The arm: its URDF (``pybullet_data:<path>`` or a path relative to the rig file) and end links."""

    urdf: str
    base_link: str
    tip_link: str


@dataclass(frozen=True)
class FingerDimensions:
    """One finger of the generated hand.

    ``palm_from_base``: the finger's base frame on the palm (z along the straight finger, x towards its
    palmar pad side, y its flexion axis). ``segment_lengths_m``: joint-to-joint lengths, proximal first
    (thumb: metacarpal, proximal, distal; other fingers: proximal, distal). ``radius_m``: capsule radius.
    """

    finger: str
    palm_from_base: Pose
    segment_lengths_m: tuple[float, ...]
    radius_m: float


@dataclass(frozen=True)
class HandGenerator:
    """Dimensions of the generated five-finger 16-DoF hand (joint limits come from the rig's ``joints``)."""

    palm_size_m: FloatArray  # (3,) thickness (x, palm normal), width (y, towards the thumb), length (z)
    palm_mass_kg: float
    segment_density_kg_m3: float
    pad_width_m: float  # width of the flat tactile module on each segment's palmar side
    pad_proud_m: float  # how far the module's surface stands out of the capsule
    joint_effort_nm: float
    joint_velocity_rad_s: float
    joint_damping: float
    fingers: tuple[FingerDimensions, ...]  # thumb, index, middle, ring, pinky


@dataclass(frozen=True)
class HandSpec:
    """The hand: ``urdf`` is ``generated`` (built from ``generator``) or a path relative to the rig file."""

    urdf: str
    root_link: str
    arm_tip_from_hand: Pose
    generator: HandGenerator | None


@dataclass(frozen=True)
class PadSpec:
    """One tactile array. Taxel (r, c) sits at pad-frame ((r - (rows-1)/2) p, (c - (cols-1)/2) p, 0);
    pad +z is the outward normal of the gripping surface; the taxel lands on force-image pixel
    (image_row + r, image_col + c)."""

    name: str
    finger: str
    kind: str  # "tip" (distal link) or "pad" (proximal link)
    link: str
    link_from_pad: Pose
    rows: int
    cols: int
    pitch_m: float
    image_row: int
    image_col: int

    @property
    def taxel_count(self) -> int:
        """rows * cols."""
        return self.rows * self.cols


@dataclass(frozen=True)
class TactileLayout:
    """The 10 pads in taxel-vector order (each row-major) and the Fx, Fy, Fz ranges (3, 2) in N."""

    pads: tuple[PadSpec, ...]
    force_ranges: FloatArray
    image_shape: tuple[int, int] = (FORCE_IMAGE_ROWS, FORCE_IMAGE_COLS)

    @property
    def taxel_count(self) -> int:
        """Total taxels over all pads (660 for the paper's hand)."""
        return sum(pad.taxel_count for pad in self.pads)


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole depth camera. ``parent_from_camera`` is the OpenCV optical frame (x right, y down,
    z forward) in ``parent`` (a link name, or ``base`` for the arm base frame)."""

    name: str
    parent: str
    parent_from_camera: Pose
    intrinsics: CameraIntrinsics  # of the depth stream (``.matrix`` is K)
    depth_scale_m: float  # metres per depth unit (0.001: uint16 millimetres)
    rate_hz: float


@dataclass(frozen=True)
class GloveMapping:
    """Linear glove -> hand joint map: q[joints[i]] = scale[i] * glove[channel_index[i]] + offset[i]."""

    channels: tuple[str, ...]  # the 20 Manus ergonomics channels, degrees
    joints: tuple[str, ...]  # the mapped hand joints
    channel_index: npt.NDArray[np.int64]  # (len(joints),) index into channels
    scale: FloatArray  # (len(joints),) rad per degree
    offset: FloatArray  # (len(joints),) rad

    def joint_positions(self, glove_deg: npt.ArrayLike) -> FloatArray:
        """Hand joint angles (F, len(joints)) rad from glove readings (F, 20) deg, not clipped to limits."""
        glove = np.asarray(glove_deg, dtype=np.float64)
        return glove[..., self.channel_index] * self.scale + self.offset


@dataclass(frozen=True)
class MocapCalibration:
    """The operator's wrist rigid body in Motive and the two calibration poses around it."""

    rigid_body: str
    rate_hz: float
    base_from_mocap: Pose  # Motive world (Y-up) in the arm base frame (Z-up)
    rigid_body_from_ee: Pose  # the robot EE (palm) frame relative to the operator's wrist rigid body


@dataclass(frozen=True)
class Rig:
    """A validated rig profile. Joint arrays are (23,) in the order of q; ``document`` is the YAML as read."""

    name: str
    arm: ArmSpec
    hand: HandSpec
    joint_names: tuple[str, ...]
    joint_lower: FloatArray  # (23,) rad
    joint_upper: FloatArray  # (23,) rad
    hand_action_joints: tuple[str, ...]
    ee_link: str
    ee_reference: FloatArray  # (3, 3) rotation R_ref in the arm base frame
    table_top_z_m: float
    tactile: TactileLayout
    cameras: tuple[CameraSpec, ...]
    glove: GloveMapping
    mocap: MocapCalibration
    robot_rate_hz: float
    tactile_rate_hz: float
    source_path: Path
    document: dict[str, Any]

    @property
    def joints(self) -> tuple[tuple[str, float, float], ...]:
        """(name, lower, upper) for each joint of q."""
        return tuple(zip(self.joint_names, self.joint_lower.tolist(), self.joint_upper.tolist()))

    @property
    def hand_action_indices(self) -> npt.NDArray[np.int64]:
        """(16,) indices into q of the hand action joints, in action order."""
        return np.array([self.joint_names.index(name) for name in self.hand_action_joints], dtype=np.int64)


def default_rig_path() -> Path:
    """Path of the default rig shipped with the package (modelled on the paper's robot)."""
    return Path(str(resources.files("formats").joinpath("rigs/default.yaml")))


def load_default_rig() -> Rig:
    """The default rig, read and validated."""
    return read_rig(default_rig_path())


def rig_camera(rig: Rig, name: str) -> CameraSpec:
    """The camera called ``name`` (KeyError listing the rig's cameras if absent)."""
    for camera in rig.cameras:
        if camera.name == name:
            return camera
    raise KeyError(f"camera {name!r} not in rig {rig.name!r}: {[c.name for c in rig.cameras]}")


def read_rig(path: str | Path) -> Rig:
    """Read and validate a rig profile: schema first, then the checks that span fields."""
    path = Path(path)
    text = read_utf8(path, "a UTF-8 rig YAML file")
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        problem = getattr(error, "problem", None) or "invalid YAML"
        raise FormatError(path, where, problem, "valid YAML") from None
    return rig_from_document(document, path)


def scale_cameras(document: dict[str, Any], factor: int, name: str) -> dict[str, Any]:
    """A copy of a rig ``document`` whose cameras have 1/``factor`` of the pixels along each side (same field
    of view), renamed ``name``: for fast simulation, where rendering bounds the speed."""
    if factor < 1:
        raise ValueError(f"scale_cameras: factor {factor}, expected >= 1")
    scaled = copy.deepcopy(document)
    for camera in scaled["cameras"]:
        for key in ("width", "height"):
            camera[key] = camera[key] // factor
        for key in ("fx", "fy", "cx", "cy"):
            camera[key] = camera[key] / factor
    scaled["name"] = name
    return scaled


def rig_from_document(document: Any, path: str | Path) -> Rig:
    """A rig from its parsed YAML ``document`` (a file's, or the copy a dataset keeps), validated as
    ``read_rig`` does; ``path`` names it in errors and relative URDF references resolve from its folder."""
    path = Path(path)
    validate(document, "rig", path)
    return _build(copy.deepcopy(document), path)


def _pose(value: dict[str, Any], path: Path, field: str) -> Pose:
    quat = np.array(value["quat_xyzw"], dtype=np.float64)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise FormatError(path, f"{field}.quat_xyzw", f"norm {norm:.6g}", "a unit quaternion")
    return Pose(np.array(value["xyz"], dtype=np.float64), quat / norm)


def _hand(document: dict[str, Any], path: Path) -> HandSpec:
    hand = document["hand"]
    mount = _pose(hand["arm_tip_from_hand"], path, "hand.arm_tip_from_hand")
    generator = None
    if hand["urdf"] == GENERATED:
        if "generator" not in hand:
            raise FormatError(
                path, "hand.generator", "missing", "a generator block when hand.urdf is 'generated'"
            )
        g = hand["generator"]
        fingers = tuple(
            FingerDimensions(
                f["finger"],
                _pose(f["palm_from_base"], path, f"hand.generator.fingers.{i}.palm_from_base"),
                tuple(float(v) for v in f["segment_lengths_m"]),
                float(f["radius_m"]),
            )
            for i, f in enumerate(g["fingers"])
        )
        names = tuple(f.finger for f in fingers)
        if names != FINGERS:
            raise FormatError(
                path, "hand.generator.fingers", f"fingers {list(names)}", f"{list(FINGERS)} in order"
            )
        for i, finger in enumerate(fingers):
            expected = 3 if finger.finger == "thumb" else 2
            if len(finger.segment_lengths_m) != expected:
                raise FormatError(
                    path,
                    f"hand.generator.fingers.{i}.segment_lengths_m",
                    f"{len(finger.segment_lengths_m)} lengths",
                    f"{expected} for the {finger.finger}",
                )
        generator = HandGenerator(
            np.array(g["palm_size_m"], dtype=np.float64),
            float(g["palm_mass_kg"]),
            float(g["segment_density_kg_m3"]),
            float(g["pad_width_m"]),
            float(g["pad_proud_m"]),
            float(g["joint_effort_nm"]),
            float(g["joint_velocity_rad_s"]),
            float(g["joint_damping"]),
            fingers,
        )
    elif "generator" in hand:
        raise FormatError(
            path, "hand.generator", f"given for hand.urdf {hand['urdf']!r}", "no generator unless 'generated'"
        )
    return HandSpec(hand["urdf"], hand["root_link"], mount, generator)


def _tactile(document: dict[str, Any], path: Path) -> TactileLayout:
    tactile = document["tactile"]
    pads = tuple(
        PadSpec(
            p["name"],
            p["finger"],
            p["kind"],
            p["link"],
            _pose(p["link_from_pad"], path, f"tactile.pads.{i}.link_from_pad"),
            int(p["rows"]),
            int(p["cols"]),
            float(p["pitch_m"]),
            int(p["image_row"]),
            int(p["image_col"]),
        )
        for i, p in enumerate(tactile["pads"])
    )
    occupied = np.full((FORCE_IMAGE_ROWS, FORCE_IMAGE_COLS), -1)
    for i, pad in enumerate(pads):
        field = f"tactile.pads.{i}"
        if pad.image_row + pad.rows > FORCE_IMAGE_ROWS or pad.image_col + pad.cols > FORCE_IMAGE_COLS:
            raise FormatError(
                path,
                field,
                f"pad {pad.name!r} covers rows {pad.image_row}-{pad.image_row + pad.rows - 1}, "
                f"columns {pad.image_col}-{pad.image_col + pad.cols - 1}",
                f"a placement inside the {FORCE_IMAGE_ROWS}x{FORCE_IMAGE_COLS} force image",
            )
        block = occupied[pad.image_row : pad.image_row + pad.rows, pad.image_col : pad.image_col + pad.cols]
        if (block >= 0).any():
            other = pads[int(block[block >= 0][0])].name
            raise FormatError(
                path,
                field,
                f"pad {pad.name!r} overlaps pad {other!r} in the force image",
                "pads on disjoint image pixels",
            )
        block[...] = i
    names = [pad.name for pad in pads]
    if len(set(names)) != len(names):
        raise FormatError(path, "tactile.pads", "duplicate pad names", "unique names")
    count = sum(pad.taxel_count for pad in pads)
    if count != TAXEL_COUNT:
        raise FormatError(path, "tactile.pads", f"{count} taxels", f"{TAXEL_COUNT}")
    ranges = tactile["force_ranges_n"]
    force_ranges = np.array([ranges["fx"], ranges["fy"], ranges["fz"]], dtype=np.float64)
    for axis, (low, high) in zip("xyz", force_ranges):
        if not low < high:
            raise FormatError(
                path, f"tactile.force_ranges_n.f{axis}", f"[{low:g}, {high:g}]", "lower < upper"
            )
    return TactileLayout(pads, force_ranges)


def _glove(document: dict[str, Any], joint_names: tuple[str, ...], path: Path) -> GloveMapping:
    glove = document["glove"]
    channels = tuple(glove["channels"])
    if len(set(channels)) != len(channels):
        raise FormatError(path, "glove.channels", "duplicate channel names", "unique names")
    joints, index, scale, offset = [], [], [], []
    for i, entry in enumerate(glove["mapping"]):
        if entry["joint"] not in joint_names:
            raise FormatError(
                path, f"glove.mapping.{i}.joint", f"{entry['joint']!r} is not in joints", "a joint of q"
            )
        if entry["joint"] in joints:
            raise FormatError(
                path, f"glove.mapping.{i}.joint", f"{entry['joint']!r} is mapped twice", "one entry per joint"
            )
        if entry["channel"] not in channels:
            raise FormatError(
                path,
                f"glove.mapping.{i}.channel",
                f"{entry['channel']!r} is not in glove.channels",
                "one of the glove channels",
            )
        joints.append(entry["joint"])
        index.append(channels.index(entry["channel"]))
        scale.append(entry["scale"])
        offset.append(entry["offset"])
    return GloveMapping(
        channels,
        tuple(joints),
        np.array(index, dtype=np.int64),
        np.array(scale, dtype=np.float64),
        np.array(offset, dtype=np.float64),
    )


def _build(document: dict[str, Any], path: Path) -> Rig:
    joints = document["joints"]
    if len(joints) != JOINT_COUNT:
        raise FormatError(
            path,
            "joints",
            f"{len(joints)} joints",
            f"{JOINT_COUNT} ({ARM_JOINT_COUNT} arm + {HAND_JOINT_COUNT} hand)",
        )
    joint_names = tuple(j["name"] for j in joints)
    for i, joint in enumerate(joints):
        if joint_names.index(joint["name"]) != i:
            raise FormatError(
                path, f"joints.{i}.name", f"{joint['name']!r} appears twice", "unique joint names"
            )
        if not joint["lower"] < joint["upper"]:
            raise FormatError(
                path, f"joints.{i}", f"lower {joint['lower']:g} >= upper {joint['upper']:g}", "lower < upper"
            )
    action = tuple(document["hand_action_joints"])
    if len(action) != HAND_JOINT_COUNT:
        raise FormatError(path, "hand_action_joints", f"{len(action)} joints", f"{HAND_JOINT_COUNT}")
    for i, name in enumerate(action):
        if name not in joint_names:
            raise FormatError(path, f"hand_action_joints.{i}", f"{name!r} is not in joints", "a joint of q")
        if action.index(name) != i:
            raise FormatError(
                path, f"hand_action_joints.{i}", f"{name!r} appears twice", "16 distinct joints"
            )
    camera_names = [c["name"] for c in document["cameras"]]
    if len(set(camera_names)) != len(camera_names):
        raise FormatError(path, "cameras", "duplicate camera names", "unique names")
    cameras = tuple(
        CameraSpec(
            c["name"],
            c["parent"],
            _pose(c["parent_from_camera"], path, f"cameras.{i}.parent_from_camera"),
            CameraIntrinsics(
                int(c["width"]),
                int(c["height"]),
                float(c["fx"]),
                float(c["fy"]),
                float(c["cx"]),
                float(c["cy"]),
            ),
            float(c["depth_scale_m"]),
            float(c["rate_hz"]),
        )
        for i, c in enumerate(document["cameras"])
    )
    mocap = document["mocap"]
    reference = _pose(
        {"xyz": [0.0, 0.0, 0.0], "quat_xyzw": document["ee_reference"]["quat_xyzw"]}, path, "ee_reference"
    )
    return Rig(
        name=document["name"],
        arm=ArmSpec(document["arm"]["urdf"], document["arm"]["base_link"], document["arm"]["tip_link"]),
        hand=_hand(document, path),
        joint_names=joint_names,
        joint_lower=np.array([j["lower"] for j in joints], dtype=np.float64),
        joint_upper=np.array([j["upper"] for j in joints], dtype=np.float64),
        hand_action_joints=action,
        ee_link=document["ee_link"],
        ee_reference=reference.matrix()[:3, :3],
        table_top_z_m=float(document["table_top_z_m"]),
        tactile=_tactile(document, path),
        cameras=cameras,
        glove=_glove(document, joint_names, path),
        mocap=MocapCalibration(
            mocap["rigid_body"],
            float(mocap["rate_hz"]),
            _pose(mocap["base_from_mocap"], path, "mocap.base_from_mocap"),
            _pose(mocap["rigid_body_from_ee"], path, "mocap.rigid_body_from_ee"),
        ),
        robot_rate_hz=float(document["robot_rate_hz"]),
        tactile_rate_hz=float(document["tactile"]["rate_hz"]),
        source_path=path,
        document=document,
    )
