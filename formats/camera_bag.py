"""A session's camera stream opened by the reader of its kind: a ROS1 bag or a ROS 2 wrapper's rosbag2."""

from __future__ import annotations

from formats.realsense_bag import RealSenseBag, open_realsense_bag
from formats.realsense_rosbag2 import DEFAULT_NAMESPACE, open_realsense_rosbag2
from formats.session import StreamEntry


def open_camera_bag(entry: StreamEntry) -> RealSenseBag:
    """The checked, open bag of a ``camera/<name>`` stream (close it, or use it as a context manager)."""
    if entry.kind == "realsense_rosbag2":
        return open_realsense_rosbag2(entry.path, entry.namespace or DEFAULT_NAMESPACE)
    return open_realsense_bag(entry.path)
