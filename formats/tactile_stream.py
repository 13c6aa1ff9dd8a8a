"""A session's tactile stream read by the reader of its kind: a ``.tactile`` log or a ROS 2 rosbag2 folder."""

from __future__ import annotations

from formats.errors import FormatError
from formats.rig import Rig
from formats.session import StreamEntry
from formats.tactile_log import TactileLog, read_tactile_log
from formats.tactile_rosbag2 import DEFAULT_TOPIC, read_tactile_rosbag2


def read_tactile_stream(entry: StreamEntry, rig: Rig) -> TactileLog:
    """The checked log of the ``tactile`` stream, with as many taxels as the rig's pads."""
    pads = rig.tactile.pads
    if entry.kind == "tactile_rosbag2":
        return read_tactile_rosbag2(
            entry.path,
            [pad.name for pad in pads],
            [pad.taxel_count for pad in pads],
            entry.topics.get("forces", DEFAULT_TOPIC),
        )
    log = read_tactile_log(entry.path)
    if log.forces.shape[1] != rig.tactile.taxel_count:
        raise FormatError(
            entry.path, None, f"{log.forces.shape[1]} taxels", f"{rig.tactile.taxel_count} as in the rig"
        )
    return log
