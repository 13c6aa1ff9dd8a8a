"""Tests of formats/robot_rosbag2.py: folders built with bare rosbags in both storages, the row-forming rule,
our writer's round trip, and the faults, each a one-line error."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from formats.errors import FormatError
from formats.robot_csv import RobotLog
from formats.robot_rosbag2 import (
    RobotTopics,
    _cdr_joint_state,
    _cdr_pose,
    read_robot_rosbag2,
    write_robot_rosbag2,
)

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
JOINTS = ("a1", "a2", "f1", "f2")
HAND = ("f1", "f2")
REFERENCE = Rotation.from_quat([0.5, 0.5, 0.5, 0.5]).as_matrix()
TOPICS = RobotTopics()
MS = 1_000_000
Q_ID = (0.0, 0.0, 0.0, 1.0)


def header(stamp_ns: int, frame: str = "") -> object:
    stamp = T["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def joint_state(stamp_ns: int, names: tuple[str, ...], positions: list[float], frame: str = "") -> object:
    return T["sensor_msgs/msg/JointState"](
        header=header(stamp_ns, frame),
        name=list(names),
        position=np.array(positions, dtype=np.float64),
        velocity=np.ones(len(names)),
        effort=np.zeros(0),
    )


def pose(
    stamp_ns: int, xyz: tuple[float, ...], quat: tuple[float, ...] = Q_ID, frame: str = "base"
) -> object:
    return T["geometry_msgs/msg/PoseStamped"](
        header=header(stamp_ns, frame),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
        ),
    )


def robot_bag(
    path: Path, storage: StoragePlugin, messages: dict[str, list[object]], types: dict | None = None
) -> Path:
    """A rosbag2 folder written with bare rosbags: ``messages`` per topic, received 1 ms after their stamps."""
    msgtypes = {
        TOPICS.joint_states: "sensor_msgs/msg/JointState",
        TOPICS.target_ee: "geometry_msgs/msg/PoseStamped",
        TOPICS.target_hand: "sensor_msgs/msg/JointState",
    } | (types or {})
    with Writer(path, version=9, storage_plugin=storage) as bag:
        for topic, sent in messages.items():
            connection = bag.add_connection(topic, msgtypes[topic], typestore=STORE)
            for i, message in enumerate(sent):
                bag.write(connection, 10**9 + i * MS, STORE.serialize_cdr(message, msgtypes[topic]))
    return path


def good_messages() -> dict[str, list[object]]:
    """Joint states every 10 ms (names shuffled, with an extra), poses at 15 and 35 ms, hand at 5 and 25 ms."""
    names = ("f2", "extra", "a2", "a1", "f1")
    return {
        TOPICS.joint_states: [
            joint_state(k * 10 * MS, names, [k + 0.4, -1.0, k + 0.2, k + 0.1, k + 0.3]) for k in range(1, 5)
        ],
        TOPICS.target_ee: [
            pose(15 * MS, (0.1, 0.2, 0.3)),
            pose(35 * MS, (0.4, 0.5, 0.6), (0.0, 0.0, 1.0, 0.0)),
        ],
        TOPICS.target_hand: [
            joint_state(5 * MS, ("f1", "f2"), [1.0, 2.0]),
            joint_state(25 * MS, ("f2", "f1"), [4.0, 3.0]),
        ],
    }


def read(path: Path) -> RobotLog:
    return read_robot_rosbag2(path, JOINTS, HAND, REFERENCE)


def fault(path: Path) -> str:
    with pytest.raises(FormatError) as error:
        read(path)
    return str(error.value)


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_reads_a_folder_written_without_our_writer(tmp_path: Path, storage: StoragePlugin) -> None:
    log = read(robot_bag(tmp_path / "robot", storage, good_messages()))
    # Rows at the joint states' stamps from the first at or after both first commands (15 ms): 20, 30, 40 ms.
    np.testing.assert_array_equal(log.t_s, [0.02, 0.03, 0.04])
    assert log.joint_names == JOINTS and log.hand_joint_names == HAND
    np.testing.assert_array_equal(
        log.joint_positions, [[k + 0.1, k + 0.2, k + 0.3, k + 0.4] for k in (2, 3, 4)]
    )
    # Each command is the latest stamped at or before the row: the 15 ms pose for 20 and 30, the 35 ms one for 40.
    np.testing.assert_array_equal(log.target_ee[:, :3], [[0.1, 0.2, 0.3], [0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    relative = Rotation.from_matrix(REFERENCE).inv()
    np.testing.assert_allclose(log.target_ee[0, 3:], relative.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(
        log.target_ee[2, 3:], (relative * Rotation.from_quat([0, 0, 1, 0])).as_rotvec(), atol=1e-12
    )
    np.testing.assert_array_equal(log.hand_targets, [[1.0, 2.0], [3.0, 4.0], [3.0, 4.0]])


def test_topics_are_renamed(tmp_path: Path) -> None:
    renamed = RobotTopics("/arm/joint_states", "/teleop/ee", "/teleop/hand")
    messages = good_messages()
    bag = robot_bag(
        tmp_path / "robot",
        StoragePlugin.MCAP,
        dict(
            zip(
                (renamed.joint_states, renamed.target_ee, renamed.target_hand), messages.values(), strict=True
            )
        ),
        {
            renamed.joint_states: "sensor_msgs/msg/JointState",
            renamed.target_ee: "geometry_msgs/msg/PoseStamped",
            renamed.target_hand: "sensor_msgs/msg/JointState",
        },
    )
    assert len(read_robot_rosbag2(bag, JOINTS, HAND, REFERENCE, renamed).t_s) == 3


def test_cdr_parsers_agree_with_rosbags() -> None:
    known = b""
    for frame in ("", "b", "base_link_frame"):
        for names in (("a",), ("lbr_iiwa_joint_1", "x", "hand_thumb_cmc"), ()):
            message = joint_state(7 * 10**9 + 5, names, [float(i) + 0.5 for i in range(len(names))], frame)
            raw = STORE.serialize_cdr(message, "sensor_msgs/msg/JointState")
            for prior in (b"", known):  # the name list parsed, or recognised as the previous one
                state = _cdr_joint_state(raw, prior)
                assert state.stamp_ns == 7 * 10**9 + 5
                np.testing.assert_array_equal(state.positions, message.position)
            known = state.names
        stamped = pose(3 * 10**9 + 1, (0.1, -0.2, 0.3), (0.5, -0.5, 0.5, 0.5), frame)
        stamp_ns, values = _cdr_pose(STORE.serialize_cdr(stamped, "geometry_msgs/msg/PoseStamped"))
        assert stamp_ns == 3 * 10**9 + 1 and values.tolist() == [0.1, -0.2, 0.3, 0.5, -0.5, 0.5, 0.5]


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_round_trip(tmp_path: Path, storage: str) -> None:
    rng = np.random.default_rng(0)
    n = 5
    written = RobotLog(
        t_s=12.5 + np.arange(n) / 100,
        joint_names=JOINTS,
        joint_positions=rng.normal(size=(n, 4)),
        target_ee=np.column_stack([rng.normal(size=(n, 3)), rng.uniform(-1, 1, (n, 3))]),
        hand_joint_names=HAND,
        hand_targets=rng.normal(size=(n, 2)),
    )
    write_robot_rosbag2(tmp_path / "robot", written, REFERENCE, storage)
    assert [p.name for p in tmp_path.iterdir()] == ["robot"]  # renamed into place, nothing left
    assert all("tmp" not in p.name for p in (tmp_path / "robot").iterdir())
    log = read(tmp_path / "robot")
    np.testing.assert_allclose(log.t_s, written.t_s, rtol=0, atol=1e-9)  # integer ns
    np.testing.assert_array_equal(log.joint_positions, written.joint_positions)
    np.testing.assert_array_equal(log.hand_targets, written.hand_targets)
    np.testing.assert_allclose(log.target_ee, written.target_ee, rtol=0, atol=1e-12)


def test_exception_while_writing_leaves_nothing(tmp_path: Path) -> None:
    log = RobotLog(np.array([0.0, 0.0]), JOINTS, np.zeros((2, 4)), np.zeros((2, 6)), HAND, np.zeros((2, 2)))
    with pytest.raises(FormatError, match='step 1, "time_s": 0.0 after 0.0, expected increasing time'):
        write_robot_rosbag2(tmp_path / "robot", log, REFERENCE)
    assert list(tmp_path.iterdir()) == []


def with_message(topic: str, index: int, message: object) -> dict[str, list[object]]:
    messages = good_messages()
    messages[topic][index] = message
    return messages


JS, EE, HAND_TOPIC = TOPICS.joint_states, TOPICS.target_ee, TOPICS.target_hand
FAULTS = {
    "missing topic": (
        {k: v for k, v in good_messages().items() if k != HAND_TOPIC},
        None,
        f'robot: topic "{HAND_TOPIC}": missing, expected a robot rosbag2 with sensor_msgs/msg/JointState messages there',
    ),
    "empty topic": (
        good_messages() | {EE: []},
        None,
        f'robot: topic "{EE}": no messages, expected a robot rosbag2 with geometry_msgs/msg/PoseStamped messages there',
    ),
    "wrong type": (
        good_messages() | {EE: [joint_state(15 * MS, HAND, [0.0, 0.0])]},
        {EE: "sensor_msgs/msg/JointState"},
        f'robot: topic "{EE}": message type sensor_msgs/msg/JointState, expected geometry_msgs/msg/PoseStamped',
    ),
    "joint missing": (
        with_message(JS, 2, joint_state(30 * MS, ("a1", "a2", "f1"), [0.0, 0.0, 0.0])),
        None,
        f'robot: "{JS}" message 2: no joint "f2", expected every joint of the rig, by name (extra names are ignored)',
    ),
    "hand joint missing": (
        with_message(HAND_TOPIC, 0, joint_state(5 * MS, ("f1",), [0.0])),
        None,
        f'robot: "{HAND_TOPIC}" message 0: no joint "f2", expected every joint of the rig, by name (extra names are ignored)',
    ),
    "names twice": (
        with_message(JS, 0, joint_state(10 * MS, JOINTS + ("a1",), [0.0] * 5)),
        None,
        f'robot: "{JS}" message 0: joint "a1" twice, expected each joint name once',
    ),
    "positions short": (
        with_message(JS, 1, joint_state(20 * MS, JOINTS, [0.0] * 3)),
        None,
        f'robot: "{JS}" message 1: 3 positions for 4 names, expected one position per name',
    ),
    "stamps not increasing": (
        with_message(JS, 2, joint_state(20 * MS, JOINTS, [0.0] * 4)),
        None,
        f'robot: "{JS}" message 2, "header.stamp (ns)": 20000000 after 20000000, expected increasing time',
    ),
    "NaN": (
        with_message(JS, 3, joint_state(40 * MS, JOINTS, [0.0, float("nan"), 0.0, 0.0])),
        None,
        f'robot: "{JS}" message 3, "position[a2]": nan, expected a finite number',
    ),
    "NaN pose": (
        with_message(EE, 1, pose(35 * MS, (0.0, float("inf"), 0.0))),
        None,
        f'robot: "{EE}" message 1, "pose.position.y": inf, expected a finite number',
    ),
    "not a rotation": (
        with_message(EE, 0, pose(15 * MS, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))),
        None,
        f'robot: "{EE}" message 0, pose.orientation: quaternion norm 0, expected 1 within 0.001',
    ),
    "commands after the joint states": (
        good_messages() | {EE: [pose(50 * MS, (0.0, 0.0, 0.0))]},
        None,
        f'robot: topic "{EE}": first command at 0.05 s, after the last joint state at 0.04 s, '
        "expected commands stamped at or before the measured joint states",
    ),
}


@pytest.mark.parametrize("name", FAULTS)
def test_faults_are_one_line(tmp_path: Path, name: str) -> None:
    messages, types, expected = FAULTS[name]
    assert fault(robot_bag(tmp_path / "robot", StoragePlugin.SQLITE3, messages, types)) == expected


def raw_bag(path: Path, damage: Callable[[bytes], bytes], i: int) -> Path:
    """The good messages as an MCAP rosbag2 folder, the raw CDR of "/joint_states" message ``i`` damaged."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, messages in good_messages().items():
            msgtype = "geometry_msgs/msg/PoseStamped" if topic == EE else "sensor_msgs/msg/JointState"
            connection = writer.add_connection(topic, msgtype, typestore=STORE)
            for k, message in enumerate(messages):
                raw = STORE.serialize_cdr(message, msgtype)
                writer.write(connection, 10**9 + k, damage(raw) if topic == JS and k == i else raw)
    return path


def test_rejects_damaged_storage_and_a_message_that_does_not_parse(tmp_path: Path) -> None:
    bag = robot_bag(tmp_path / "robot", StoragePlugin.SQLITE3, good_messages())
    (db,) = bag.glob("*.db3")
    db.write_bytes(b"not a database" * 100)
    assert fault(bag).startswith("metadata.yaml: cannot be decoded (")
    assert fault(raw_bag(tmp_path / "cut", lambda raw: raw[:20], 1)).startswith(
        f'cut: "{JS}" message 1: cannot be decoded ('
    )


def test_rejects_a_message_that_rosbags_does_not_parse(tmp_path: Path) -> None:
    # Regression (fuzzing): bytes after a joint state pass our parser, but rosbags', which reads a new
    # name list, raised SerdeError as a traceback.
    assert fault(raw_bag(tmp_path / "long", lambda raw: bytes(raw) + bytes(16), 0)).startswith(
        f'long: "{JS}" message 0: cannot be decoded (SerdeError: CDR message size mismatch'
    )


def test_rejects_a_folder_without_metadata(tmp_path: Path) -> None:
    (tmp_path / "robot").mkdir()
    assert (
        fault(tmp_path / "robot")
        == "robot: no metadata.yaml, expected a rosbag2 folder as ros2 bag record writes it"
    )
