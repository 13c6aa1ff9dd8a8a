"""The tactile stream as a rosbag2 folder: one std_msgs/msg/Float32MultiArray of taxel forces per frame.

PaXini publishes no ROS message, and ROS has none for taxel forces, so this convention is ours
(docs/formats/devices.md). It needs no custom message package, so ``ros2 bag``, Foxglove and rosbags
read it as they are:

- topic ``/tactile/forces`` (``DEFAULT_TOPIC``; a session manifest may rename it);
- ``layout.dim`` = [taxels: size T, stride 3T; axes: size 3, stride 3], ``data_offset`` 0, so ``data``
  is the row-major (T, 3) array of one frame: Fx, Fy tangential and Fz normal to the pad, in N, float32
  as the .tactile log stores them. Dimension labels are written (``taxels``, ``Fx,Fy,Fz``), not read;
- taxels pad by pad in the rig's pad order, each pad row-major: the message carries no pad names, the
  rig profile gives them and their taxel counts;
- the frame's time is the bag's receive time (the recording host's clock): the message has no header.

The result is the ``TactileLog`` a ``.tactile`` log gives.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Writer

from formats.errors import FormatError
from formats.rosbags_io import (
    NS_PER_S,
    create_rosbag2,
    message_locator,
    open_rosbag2,
    require_stored,
    require_topic,
    ros2_typestore,
    topic_messages,
    write_cdr,
)
from formats.tactile_log import AXES, TactileLog, TactileWriter, check_forces_finite, check_layout
from formats.timeseries import Locate, check_increasing

FORCES_TYPE = "std_msgs/msg/Float32MultiArray"
DEFAULT_TOPIC = "/tactile/forces"
DIM_LABELS = ("taxels", ",".join(AXES))


def read_tactile_rosbag2(
    path: str | Path,
    pad_names: Sequence[str],
    taxels_per_pad: Sequence[int],
    topic: str = DEFAULT_TOPIC,
) -> TactileLog:
    """Read the tactile frames of the rosbag2 folder ``path``, each checked against the rig's pads
    (``pad_names``, ``taxels_per_pad``), with the checks of a ``.tactile`` log."""
    path = Path(path)
    pad_names, taxels_per_pad = tuple(pad_names), tuple(int(n) for n in taxels_per_pad)
    taxels = sum(taxels_per_pad)
    expected = ((taxels, taxels * len(AXES)), (len(AXES), len(AXES)))
    store = ros2_typestore()

    def parse(connection: Connection, i: int, raw: bytes) -> npt.NDArray[np.float32]:
        message = store.deserialize_cdr(raw, FORCES_TYPE)
        where = message_locator(connection.topic)(i)
        sizes = [int(d.size) for d in message.layout.dim]
        if sizes != [taxels, len(AXES)]:
            raise FormatError(
                path,
                f"{where}, layout.dim",
                f"sizes {sizes}",
                f"[{taxels}, {len(AXES)}]: the rig's {taxels} taxels, then Fx, Fy, Fz",
            )
        found = (tuple((int(d.size), int(d.stride)) for d in message.layout.dim), message.layout.data_offset)
        if found != (expected, 0) or len(message.data) != taxels * len(AXES):
            raise FormatError(
                path,
                f"{where}, layout",
                f"strides {[s for _, s in found[0]]}, data_offset {found[1]}, {len(message.data)} values",
                f"strides {[s for _, s in expected]}, data_offset 0, {taxels * len(AXES)} values (row-major)",
            )
        return np.asarray(message.data, dtype=np.float32).reshape(taxels, len(AXES))

    reader = open_rosbag2(path)
    try:
        connections = {c.topic: c for c in reader.connections}
        connection = require_topic(path, connections, topic, FORCES_TYPE, "a tactile rosbag2")
        require_stored(path, reader, [connection])
        stamps, frames = [], []
        for _, _, received_ns, forces in topic_messages(path, reader, [connection], parse):
            stamps.append(received_ns)
            frames.append(forces)
    finally:
        reader.close()
    locate: Locate = message_locator(topic)
    stamps_ns = np.array(stamps, dtype=np.int64)
    check_increasing(path, stamps_ns, "receive time (ns)", locate)
    forces = np.stack(frames)
    check_forces_finite(path, forces, lambda start: lambda row: locate(start + row))
    forces.flags.writeable = False  # as the .tactile reader's memmap
    return TactileLog(
        t_s=stamps_ns / NS_PER_S, forces=forces, pad_names=pad_names, taxels_per_pad=taxels_per_pad
    )


class TactileRosbag2Writer(TactileWriter):
    """Appends frames to a tactile rosbag2 folder, written under a temporary name and renamed at close."""

    def __init__(
        self,
        path: Path,
        pad_names: tuple[str, ...],
        taxels_per_pad: tuple[int, ...],
        stack: ExitStack,
        bag: Writer,
        connection: Connection,
    ):
        super().__init__(path, pad_names, taxels_per_pad, stack)
        self._bag = bag
        self._connection = connection
        self._last_ns = -1
        types = ros2_typestore().types
        taxels = sum(taxels_per_pad)
        self._layout = types["std_msgs/msg/MultiArrayLayout"](
            dim=[
                types["std_msgs/msg/MultiArrayDimension"](label=label, size=size, stride=stride)
                for label, size, stride in zip(
                    DIM_LABELS, (taxels, len(AXES)), (taxels * len(AXES), len(AXES)), strict=True
                )
            ],
            data_offset=0,
        )

    @classmethod
    def create(
        cls,
        path: str | Path,
        pad_names: Sequence[str],
        taxels_per_pad: Sequence[int],
        storage: Literal["sqlite3", "mcap"] = "mcap",
        topic: str = DEFAULT_TOPIC,
    ) -> TactileRosbag2Writer:
        """Start the bag folder ``path`` for these pads; ``storage`` is sqlite3 or mcap."""
        path = Path(path)
        pad_names, taxels_per_pad = tuple(pad_names), tuple(int(n) for n in taxels_per_pad)
        check_layout(path, pad_names, taxels_per_pad)
        stack, bag = create_rosbag2(path, storage)
        connection = bag.add_connection(topic, FORCES_TYPE, typestore=ros2_typestore())
        return cls(path, pad_names, taxels_per_pad, stack, bag, connection)

    def _append(self, t_s: float, forces: npt.NDArray) -> None:
        stamp_ns = round(t_s * NS_PER_S)  # the receive time: rosbag2 stores integer ns >= 0
        where = f"frame {self.frames}, t_s"
        if stamp_ns < 0:
            raise FormatError(self.path, where, f"{t_s!r}", "a time >= 0 s (ROS time)")
        if stamp_ns <= self._last_ns:
            raise FormatError(
                self.path, where, f"{t_s!r} in the ns of the frame before", "frames 1 ns apart or more"
            )
        store = ros2_typestore()
        message = store.types[FORCES_TYPE](
            layout=self._layout, data=np.ascontiguousarray(forces, dtype=np.float32).reshape(-1)
        )
        write_cdr(self._bag, self._connection, store, stamp_ns, message)
        self._last_ns = stamp_ns
