"""What the bag readers and writers share through the ``rosbags`` library: topic checks, message
locators, and rosbag2 folders opened with their checks and written under a temporary name.

A rosbag2 folder holds ``metadata.yaml`` and its storage files, sqlite3 (``.db3``, ROS 2 Humble's
default) or MCAP (Jazzy's), messages in CDR. The camera, robot and tactile readers of rosbag2 folders
(formats/realsense_rosbag2.py, robot_rosbag2.py, tactile_rosbag2.py) open and write them here.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import ExitStack
from functools import cache
from pathlib import Path
from typing import TypeVar

import apsw
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from formats.atomic import atomic_path
from formats.decoding import decoding
from formats.errors import FormatError
from formats.timeseries import Locate

METADATA = "metadata.yaml"
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
ROSBAG2_VERSION = 8  # Humble's metadata version; Jazzy reads it too
ROSBAG2_EXPECTED = "a rosbag2 folder (metadata.yaml and its sqlite3 or MCAP files) whose messages parse"
# What rosbags raises on damaged metadata, storage or messages: ReaderError; apsw's errors, through which
# its sqlite3 storage reads (sqlite3's too); SerdeError, a CDR message that does not parse; MemoryError
# and OverflowError, an MCAP record length damaged past what one read of it can allocate.
ROSBAG2_ERRORS = (ReaderError, apsw.Error, sqlite3.Error, SerdeError, MemoryError, OverflowError)
NS_PER_S = 1_000_000_000
T = TypeVar("T")


@cache
def ros2_typestore() -> Typestore:
    """The message definitions of ROS 2 Humble, which rosbags ships: no type registration needed
    (built once; nothing registers types in it)."""
    return get_typestore(Stores.ROS2_HUMBLE)


def message_locator(topic: str) -> Locate:
    """``locate`` for the messages of one topic: ``'"/joint_states" message 7'``."""

    def locate(row: int) -> str:
        return f'"{topic}" message {row}'

    return locate


def require_topic(
    path: Path, connections: Mapping[str, Connection], topic: str, msgtype: str, what: str
) -> Connection:
    """The connection of ``topic``; a missing or empty topic, or another message type, is a FormatError.

    ``what`` names the bag for the message: ``"a RealSense bag"``.
    """
    connection = connections.get(topic)
    if connection is None or connection.msgcount == 0:
        raise FormatError(
            path,
            f'topic "{topic}"',
            "missing" if connection is None else "no messages",
            f"{what} with {msgtype} messages there",
        )
    if connection.msgtype != msgtype:
        raise FormatError(path, f'topic "{topic}"', f"message type {connection.msgtype}", msgtype)
    return connection


def open_rosbag2(path: str | Path) -> Reader:
    """The open reader of the rosbag2 folder ``path``, whose files must lie inside it."""
    path = Path(path)
    if not (path / METADATA).is_file():
        raise FormatError(path, None, f"no {METADATA}", "a rosbag2 folder as ros2 bag record writes it")
    root = path.resolve()
    for entry in path.iterdir():
        if root not in entry.resolve().parents:  # a storage file linked out of its folder
            raise FormatError(
                path, entry.name, "resolves outside the bag folder (symlink)", "a file inside it"
            )
    reader = Reader(path)
    with decoding(path / METADATA, ROSBAG2_EXPECTED, None, ROSBAG2_ERRORS):
        reader.open()  # closes what it opened when it fails
    return reader


def require_stored(path: Path, reader: Reader, connections: Iterable[Connection]) -> None:
    """Each of ``connections`` that metadata.yaml counts messages of has a first message in the storage.

    rosbags gives a topic's messages only where its metadata entry (name, type, serialization format, QoS
    profiles, type hash) matches the storage's, and none, silently, where they differ: a damaged entry,
    or a ROS 2 Foxy bag that wrote infinite QoS durations differently in the two (ros2/rosbag2#656).
    Checked for the topics a stream reads only, so that a mismatch elsewhere in the bag does not matter.
    """
    for connection in connections:
        if connection.msgcount == 0:
            continue
        messages = reader.messages([connection])
        with decoding(path, ROSBAG2_EXPECTED, None, ROSBAG2_ERRORS):
            first = next(messages, None)
        messages.close()
        if first is None:
            raise FormatError(
                path / METADATA,
                f'topic "{connection.topic}"',
                f"{connection.msgcount} messages, none of them in the storage files",
                "the name, type, serialization format, QoS profiles and type hash the storage gives it",
            )


def topic_messages(
    path: Path,
    reader: Reader,
    connections: Sequence[Connection],
    parse: Callable[[Connection, int, bytes], T],
) -> Iterator[tuple[str, int, int, T]]:
    """Yield ``(topic, index in its topic, receive time ns, parse(connection, index, raw))`` for the
    messages of ``connections`` in one pass over the bag. Damaged storage, or a message ``parse`` fails
    on, is a FormatError naming it; a FormatError that ``parse`` raises passes through."""
    counts = {connection.topic: 0 for connection in connections}
    with decoding(path, ROSBAG2_EXPECTED, None, ROSBAG2_ERRORS):
        for connection, received_ns, raw in reader.messages(list(connections)):
            i = counts[connection.topic]
            counts[connection.topic] += 1
            where = message_locator(connection.topic)(i)
            with decoding(path, f"a CDR {connection.msgtype}", where, ROSBAG2_ERRORS):
                parsed = parse(connection, i, raw)
            yield connection.topic, i, received_ns, parsed


def cdr_header(raw: bytes | memoryview) -> tuple[int, int]:
    """A CDR message's std_msgs/Header: its stamp in ns and the offset just past its frame_id.

    CDR: a 4-byte encapsulation header (0x00 0x01 for little-endian, as ROS 2 writes), then each field
    aligned to its size counted from byte 4; strings carry a uint32 length that includes their NUL.
    """
    if bytes(raw[:2]) != b"\x00\x01":
        raise ValueError(f"CDR encapsulation {bytes(raw[:2]).hex()}, expected 0001 (little-endian)")
    sec, nsec, frame_id_length = struct.unpack_from("<iII", raw, 4)
    return sec * NS_PER_S + nsec, 16 + frame_id_length


def cdr_aligned(offset: int, size: int = 4) -> int:
    """``offset`` rounded up to a multiple of ``size`` bytes of the CDR body (which starts at byte 4)."""
    return 4 + -(-(offset - 4) // size) * size


def ros_header(typestore: Typestore, stamp_ns: int, frame_id: str, seq: int | None = None) -> object:
    """A std_msgs/Header at ``stamp_ns``; ``seq`` only for ROS1, whose headers have one."""
    types = typestore.types
    stamp = types["builtin_interfaces/msg/Time"](sec=stamp_ns // NS_PER_S, nanosec=stamp_ns % NS_PER_S)
    sequence = {} if seq is None else {"seq": seq}
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id, **sequence)


def write_cdr(
    bag: Writer, connection: Connection, typestore: Typestore, stamp_ns: int, message: object
) -> None:
    """Append ``message`` to a rosbag2 ``bag``, received at ``stamp_ns``."""
    bag.write(connection, stamp_ns, typestore.serialize_cdr(message, connection.msgtype))


def create_rosbag2(path: Path, storage: str) -> tuple[ExitStack, Writer]:
    """An open rosbag2 writer of the folder ``path``, under a temporary name until the stack closes.

    ``storage``: ``"sqlite3"`` (Humble's default) or ``"mcap"`` (Jazzy's). Closing the returned stack
    finishes the bag and renames it into place; unwinding it with an exception leaves nothing.
    """
    if storage not in STORAGES:
        raise FormatError(path, "storage", f"{storage!r}", "'sqlite3' or 'mcap'")
    stack = ExitStack()
    tmp = stack.enter_context(atomic_path(path))
    # rosbag2 names its storage file after its folder: write it in a folder of the final name inside
    # the temporary one, then move its files up, so that no temporary name is left in the bag.
    tmp.mkdir()
    bag = Writer(tmp / path.name, version=ROSBAG2_VERSION, storage_plugin=STORAGES[storage])
    with decoding(path, "a new rosbag2 folder", None, (WriterError,)):
        bag.open()
    stack.callback(_move_up, tmp / path.name)
    stack.callback(bag.close)
    return stack, bag


def _move_up(folder: Path) -> None:
    """Move the files of ``folder`` into its parent and remove it."""
    if folder.is_dir():
        for entry in folder.iterdir():
            entry.rename(folder.parent / entry.name)
        folder.rmdir()
