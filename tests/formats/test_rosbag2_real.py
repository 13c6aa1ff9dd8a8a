"""The rosbag2 readers on two real bags written by ROS 2's own recorder (fixtures/real-rosbag2/README.md):
the container opens in both storages, and a bag without a stream's topics, or with another message type
on them, is refused in one line naming the folder, the topic and what was expected."""

from __future__ import annotations

from pathlib import Path

import pytest

from formats.errors import FormatError
from formats.realsense_rosbag2 import open_realsense_rosbag2
from formats.rig import load_default_rig
from formats.robot_rosbag2 import RobotTopics, read_robot_rosbag2
from formats.rosbags_io import open_rosbag2, require_stored
from formats.tactile_rosbag2 import read_tactile_rosbag2

REAL = Path(__file__).parent / "fixtures" / "real-rosbag2"
BAGS = [REAL / "talker-mcap", REAL / "talker-sqlite3"]
RIG = load_default_rig()
PADS = ([p.name for p in RIG.tactile.pads], [p.taxel_count for p in RIG.tactile.pads])


def read_robot(path: Path, topics: RobotTopics | None = None) -> object:
    return read_robot_rosbag2(
        path, RIG.joint_names, RIG.hand_action_joints, RIG.ee_reference, topics or RobotTopics()
    )


@pytest.mark.parametrize("bag", BAGS, ids=lambda p: p.name)
def test_a_real_bag_opens_with_its_topics(bag: Path) -> None:
    reader = open_rosbag2(bag)
    try:
        found = {(c.topic, c.msgtype, c.msgcount) for c in reader.connections}
    finally:
        reader.close()
    assert ("/topic", "std_msgs/msg/String", 10) in found
    assert ("/rosout", "rcl_interfaces/msg/Log", 10) in found


@pytest.mark.parametrize("bag", BAGS, ids=lambda p: p.name)
@pytest.mark.parametrize(
    ("read", "topic", "expected"),
    [
        (open_realsense_rosbag2, "/camera/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image"),
        (read_robot, "/joint_states", "sensor_msgs/msg/JointState"),
        (lambda bag: read_tactile_rosbag2(bag, *PADS), "/tactile/forces", "std_msgs/msg/Float32MultiArray"),
    ],
    ids=["camera", "robot", "tactile"],
)
def test_a_bag_without_the_streams_topic_is_refused_in_one_line(bag, read, topic, expected) -> None:
    with pytest.raises(FormatError) as error:
        read(bag)
    message = str(error.value)
    assert "\n" not in message and bag.name in message and topic in message and expected in message


@pytest.mark.parametrize("bag", BAGS, ids=lambda p: p.name)
def test_another_message_type_on_the_topic_is_refused_in_one_line(bag: Path) -> None:
    for read in (
        lambda: read_tactile_rosbag2(bag, *PADS, topic="/topic"),
        lambda: read_robot(bag, RobotTopics(joint_states="/topic")),
    ):
        with pytest.raises(FormatError) as error:
            read()
        message = str(error.value)
        assert "\n" not in message and bag.name in message and "std_msgs/msg/String" in message


@pytest.mark.parametrize("bag", BAGS, ids=lambda p: p.name)
def test_a_topic_whose_qos_differs_in_metadata_and_storage_is_refused_in_one_line(bag: Path) -> None:
    # These bags' metadata.yaml and storage give /topic different infinite QoS durations (ros2/rosbag2#656),
    # so rosbags reads none of its messages: a stream reading such a topic must say so, not read nothing.
    reader = open_rosbag2(bag)
    try:
        topic = next(c for c in reader.connections if c.topic == "/topic")
        with pytest.raises(FormatError) as error:
            require_stored(bag, reader, [topic])
    finally:
        reader.close()
    message = str(error.value)
    assert "\n" not in message and "metadata.yaml" in message and '"/topic"' in message and "QoS" in message
