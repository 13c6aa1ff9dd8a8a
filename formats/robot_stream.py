"""A session's robot stream read by the reader of its kind: a robot CSV or a ROS 2 rosbag2 folder."""

from __future__ import annotations

from formats.rig import Rig
from formats.robot_csv import RobotLog, read_robot_csv
from formats.robot_rosbag2 import RobotTopics, read_robot_rosbag2
from formats.session import StreamEntry


def read_robot_stream(entry: StreamEntry, rig: Rig) -> RobotLog:
    """The checked log of the ``robot`` stream, with the rig's joints in the rig's order."""
    if entry.kind == "robot_rosbag2":
        return read_robot_rosbag2(
            entry.path, rig.joint_names, rig.hand_action_joints, rig.ee_reference, RobotTopics(**entry.topics)
        )
    return read_robot_csv(entry.path, rig.joint_names, rig.hand_action_joints)
