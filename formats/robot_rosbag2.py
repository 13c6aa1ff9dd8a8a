"""The robot stream as a rosbag2 folder, the way a ROS 2 rig records its controller's topics.

Three topics (defaults in ``RobotTopics``; a session manifest may rename them):

- ``/joint_states``: sensor_msgs/msg/JointState, the measured position of every rig joint (arm and
  hand), as ros2_control's joint_state_broadcaster publishes them. Joints are matched by name: any
  order, extra names ignored, a missing one is an error.
- ``/target_ee_pose``: geometry_msgs/msg/PoseStamped, the commanded palm pose in the arm base frame.
  The orientation is the absolute quaternion R; the reader turns it into the rig's 6-D pose (rotation
  vector of R_ref^T R, docs/rig.md), so it needs the rig's ``ee_reference``.
- ``/target_hand_joints``: sensor_msgs/msg/JointState, the commanded hand joint positions, by name.

Times are ``header.stamp`` (the controller's clock). The three topics need not share stamps: there is
one row per measured joint state, and each command is the latest one stamped at or before it (the
controller holds its last command until the next arrives). Joint states stamped before the first of
either command are dropped. The result is the ``RobotLog`` a robot CSV gives.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader
from scipy.spatial.transform import Rotation

from formats.errors import FormatError
from formats.robot_csv import RobotLog, log_table
from formats.rosbags_io import (
    NS_PER_S,
    cdr_aligned,
    cdr_header,
    create_rosbag2,
    message_locator,
    open_rosbag2,
    require_stored,
    require_topic,
    ros2_typestore,
    ros_header,
    topic_messages,
    write_cdr,
)
from formats.timeseries import check_finite, check_increasing, check_unit_quaternions

logger = logging.getLogger(__name__)

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
BASE_FRAME = "base"  # the arm base frame the commanded pose is written in (docs/formats/raw-session.md)
POSE_FIELDS = tuple(f"pose.position.{a}" for a in "xyz") + tuple(f"pose.orientation.{a}" for a in "xyzw")
WHAT = "a robot rosbag2"


@dataclass(frozen=True)
class RobotTopics:
    """The topics of a robot stream; field names are the keys of a manifest's ``topics``."""

    joint_states: str = "/joint_states"
    target_ee: str = "/target_ee_pose"
    target_hand: str = "/target_hand_joints"


@dataclass(frozen=True)
class _Series:
    """One topic read: (N,) header stamps in ns and its (N, C) values."""

    topic: str
    stamps_ns: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]


def read_robot_rosbag2(
    path: str | Path,
    joint_names: Sequence[str],
    hand_joint_names: Sequence[str],
    ee_reference: npt.ArrayLike,
    topics: RobotTopics = RobotTopics(),
) -> RobotLog:
    """Read the robot topics of the rosbag2 folder ``path`` into the rig's joint order, with every check
    of a robot CSV; ``ee_reference`` (3, 3) is the rig's R_ref of the 6-D EE pose."""
    path = Path(path)
    joint_names, hand_joint_names = tuple(joint_names), tuple(hand_joint_names)
    reader = open_rosbag2(path)
    try:
        measured, target_ee, target_hand = _read_topics(path, reader, topics, joint_names, hand_joint_names)
    finally:
        reader.close()
    ee6 = np.concatenate([target_ee.values[:, :3], _relative_rotvec(path, target_ee, ee_reference)], axis=1)
    first_ns = int(max(target_ee.stamps_ns[0], target_hand.stamps_ns[0]))
    keep = measured.stamps_ns >= first_ns
    if not keep.any():
        late = target_ee if target_ee.stamps_ns[0] == first_ns else target_hand
        raise FormatError(
            path,
            f'topic "{late.topic}"',
            f"first command at {first_ns / NS_PER_S!r} s, after the last joint state "
            f"at {int(measured.stamps_ns[-1]) / NS_PER_S!r} s",
            "commands stamped at or before the measured joint states",
        )
    stamps_ns = measured.stamps_ns[keep]
    if not keep.all():
        logger.info("%s: %d joint states before the first command dropped", path, int((~keep).sum()))

    def latest(series: _Series, values: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return values[np.searchsorted(series.stamps_ns, stamps_ns, side="right") - 1]

    return RobotLog(
        t_s=stamps_ns / NS_PER_S,
        joint_names=joint_names,
        joint_positions=measured.values[keep],
        target_ee=latest(target_ee, ee6),
        hand_joint_names=hand_joint_names,
        hand_targets=latest(target_hand, target_hand.values),
    )


def write_robot_rosbag2(
    path: str | Path,
    log: RobotLog,
    ee_reference: npt.ArrayLike,
    storage: Literal["sqlite3", "mcap"] = "mcap",
    topics: RobotTopics = RobotTopics(),
) -> None:
    """Write ``log`` as the rosbag2 folder ``path`` (temporary folder, then rename): per step, the measured
    joint state, the commanded pose and the commanded hand joints, all stamped at the step's time."""
    path = Path(path)
    log_table(path, log)  # the robot CSV writer's checks: shapes, names, finite values, increasing time
    stamps_ns = np.round(log.t_s * NS_PER_S).astype(np.int64)
    if stamps_ns[0] < 0:
        raise FormatError(path, "step 0, t_s", f"{float(log.t_s[0])!r}", "a time >= 0 s (ROS time)")
    check_increasing(path, stamps_ns, "t_s (ns)", lambda row: f"step {row}")
    rotation = Rotation.from_matrix(np.asarray(ee_reference, dtype=np.float64)) * Rotation.from_rotvec(
        log.target_ee[:, 3:]
    )
    quats = rotation.as_quat().reshape(-1, 4)  # xyzw
    store = ros2_typestore()
    types = store.types
    stack, bag = create_rosbag2(path, storage)
    with stack:
        connections = {
            topic: bag.add_connection(topic, msgtype, typestore=store)
            for topic, msgtype in (
                (topics.joint_states, JOINT_STATE_TYPE),
                (topics.target_ee, POSE_TYPE),
                (topics.target_hand, JOINT_STATE_TYPE),
            )
        }

        def joint_state(stamp_ns: int, names: tuple[str, ...], positions: npt.NDArray) -> object:
            empty = np.zeros(0)
            return types[JOINT_STATE_TYPE](
                header=ros_header(store, stamp_ns, ""),
                name=list(names),
                position=np.asarray(positions, dtype=np.float64),
                velocity=empty,
                effort=empty,
            )

        for i, stamp_ns in enumerate(stamps_ns.tolist()):
            x, y, z = log.target_ee[i, :3].tolist()
            qx, qy, qz, qw = quats[i].tolist()
            pose = types[POSE_TYPE](
                header=ros_header(store, stamp_ns, BASE_FRAME),
                pose=types["geometry_msgs/msg/Pose"](
                    position=types["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                    orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
            for topic, message in (
                (topics.joint_states, joint_state(stamp_ns, log.joint_names, log.joint_positions[i])),
                (topics.target_ee, pose),
                (topics.target_hand, joint_state(stamp_ns, log.hand_joint_names, log.hand_targets[i])),
            ):
                write_cdr(bag, connections[topic], store, stamp_ns, message)
    logger.info("wrote %d robot steps to %s", len(stamps_ns), path)


def _read_topics(
    path: Path,
    reader: Reader,
    topics: RobotTopics,
    joint_names: tuple[str, ...],
    hand_joint_names: tuple[str, ...],
) -> tuple[_Series, _Series, _Series]:
    """The measured joints, the commanded pose (N, 7: xyz, quaternion xyzw) and the commanded hand
    joints, read in one pass over the bag and checked."""
    connections = {c.topic: c for c in reader.connections}
    wanted = {
        topics.joint_states: (JOINT_STATE_TYPE, joint_names),
        topics.target_ee: (POSE_TYPE, None),
        topics.target_hand: (JOINT_STATE_TYPE, hand_joint_names),
    }
    if len(wanted) < 3:
        raise FormatError(path, "topics", "two of the robot topics are one topic", "three different topics")
    chosen = [
        require_topic(path, connections, topic, msgtype, WHAT) for topic, (msgtype, _) in wanted.items()
    ]
    require_stored(path, reader, chosen)
    store = ros2_typestore()
    columns: dict[tuple[str, bytes, int], npt.NDArray[np.int64]] = {}  # per name list seen
    last_names: dict[str, bytes] = {}

    def parse(connection: Connection, i: int, raw: bytes) -> tuple[int, npt.NDArray[np.float64]]:
        names = wanted[connection.topic][1]
        if names is None:
            return _cdr_pose(raw)
        state = _cdr_joint_state(raw, last_names.get(connection.topic, b""))
        last_names[connection.topic] = state.names
        key = (connection.topic, state.names, len(state.positions))
        if key not in columns:  # a new name list: read its names the slow way, once
            found = tuple(store.deserialize_cdr(raw, JOINT_STATE_TYPE).name)
            columns[key] = _columns(path, message_locator(connection.topic)(i), found, key[2], names)
        return state.stamp_ns, state.positions[columns[key]]

    stamps: dict[str, list[int]] = {topic: [] for topic in wanted}
    rows: dict[str, list[npt.NDArray[np.float64]]] = {topic: [] for topic in wanted}
    for topic, _, _, (stamp_ns, row) in topic_messages(path, reader, chosen, parse):
        stamps[topic].append(stamp_ns)
        rows[topic].append(row)
    series = []
    for topic, (_, names) in wanted.items():
        locate = message_locator(topic)
        stamps_ns = np.array(stamps[topic], dtype=np.int64)
        check_increasing(path, stamps_ns, "header.stamp (ns)", locate)
        values = np.stack(rows[topic])
        fields = POSE_FIELDS if names is None else tuple(f"position[{name}]" for name in names)
        check_finite(path, values, fields, locate)
        series.append(_Series(topic, stamps_ns, values))
    return series[0], series[1], series[2]


def _cdr_pose(raw: bytes | memoryview) -> tuple[int, npt.NDArray[np.float64]]:
    """A CDR PoseStamped's stamp (ns) and its (7,) position xyz and quaternion xyzw: after the header,
    seven 8-aligned float64 values."""
    stamp_ns, offset = cdr_header(raw)
    return stamp_ns, np.frombuffer(raw, "<f8", count=7, offset=cdr_aligned(offset, 8))


@dataclass(frozen=True)
class _JointState:
    """What the reader needs of a sensor_msgs/msg/JointState."""

    stamp_ns: int
    names: bytes  # the serialised name list: equal bytes, equal names
    positions: npt.NDArray[np.float64]


def _cdr_joint_state(raw: bytes | memoryview, known_names: bytes) -> _JointState:
    """Parse a CDR JointState's stamp, name list (as bytes) and positions without building its strings:
    rosbags' deserialiser spends most of its time on them, and a rig publishes the same names every time,
    so a name list equal to ``known_names`` (the previous message's) is only compared.

    After the header: the names (uint32 count, then each string as uint32 length with its NUL and the
    bytes, 4-aligned), then the positions (uint32 count, float64 values 8-aligned); velocity and effort
    follow, unread.
    """
    stamp_ns, offset = cdr_header(raw)
    start = cdr_aligned(offset)
    if known_names and raw[start : start + len(known_names)] == known_names:
        offset = start + len(known_names)
    else:
        (count,) = struct.unpack_from("<I", raw, start)
        offset = start + 4
        for _ in range(count):
            (length,) = struct.unpack_from("<I", raw, cdr_aligned(offset))
            offset = cdr_aligned(offset) + 4 + length
    positions_at = cdr_aligned(offset)
    (positions,) = struct.unpack_from("<I", raw, positions_at)
    values = np.frombuffer(raw, "<f8", count=positions, offset=cdr_aligned(positions_at + 4, 8))
    return _JointState(stamp_ns, bytes(raw[start:offset]), values)


def _columns(
    path: Path, where: str, found: tuple[str, ...], positions: int, names: tuple[str, ...]
) -> npt.NDArray[np.int64]:
    """Where each of ``names`` sits in a JointState's name list ``found``; the first fault is an error."""
    if positions != len(found):
        raise FormatError(
            path, where, f"{positions} positions for {len(found)} names", "one position per name"
        )
    index: dict[str, int] = {}
    for k, name in enumerate(found):
        if name in index:
            raise FormatError(path, where, f'joint "{name}" twice', "each joint name once")
        index[name] = k
    for name in names:
        if name not in index:
            raise FormatError(
                path, where, f'no joint "{name}"', "every joint of the rig, by name (extra names are ignored)"
            )
    return np.array([index[name] for name in names], dtype=np.int64)


def _relative_rotvec(path: Path, pose: _Series, ee_reference: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The (N, 3) rotation vectors of R_ref^T R from the poses' unit quaternions."""
    quats = pose.values[:, 3:]
    locate = message_locator(pose.topic)
    check_unit_quaternions(path, quats, lambda row: f"{locate(row)}, pose.orientation")
    reference = Rotation.from_matrix(np.asarray(ee_reference, dtype=np.float64))
    return (reference.inv() * Rotation.from_quat(quats)).as_rotvec().reshape(-1, 3)
