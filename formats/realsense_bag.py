"""RealSense recordings as ROS1 bags: depth (16UC1, mm) and color (rgb8) images with their camera_info.

Topics are the ones librealsense writes, so a bag from the RealSense Viewer reads here and ours open there:
depth on ``/device_0/sensor_0/Depth_0/...``, color on ``/device_0/sensor_1/Color_0/...``, and the depth scale
(meters per depth unit) as a ``std_msgs/Float32`` on ``/device_0/sensor_0/option/Depth Units/value``. Image
times are the message ``header.stamp``, seconds on the camera's clock. Bags are read and written with the pure
Python ``rosbags`` package; opening a bag checks every image header, then images are read one at a time.

``RealSenseBag`` reads through a ``BagLayout`` (which topics) and a ``BagCodec`` (how messages are
serialised), so the ROS 2 wrapper's rosbag2 folders (formats/realsense_rosbag2.py) get the same checks.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import logging
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal, Self

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Reader, ReaderError, Writer
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from formats.atomic import AtomicWriter, atomic_path
from formats.camera import CameraIntrinsics
from formats.decoding import decoding
from formats.errors import FormatError
from formats.rosbags_io import NS_PER_S, message_locator, require_topic, ros_header
from formats.timeseries import check_increasing

logger = logging.getLogger(__name__)

DEPTH_TOPIC = "/device_0/sensor_0/Depth_0/image/data"
DEPTH_INFO_TOPIC = "/device_0/sensor_0/Depth_0/info/camera_info"
COLOR_TOPIC = "/device_0/sensor_1/Color_0/image/data"
COLOR_INFO_TOPIC = "/device_0/sensor_1/Color_0/info/camera_info"
DEPTH_UNITS_TOPIC = "/device_0/sensor_0/option/Depth Units/value"
IMAGE_TYPE = "sensor_msgs/msg/Image"
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
FLOAT_TYPE = "std_msgs/msg/Float32"
DEFAULT_DEPTH_SCALE_M = 0.001  # librealsense's default Depth Units for D400 cameras: 1 unit = 1 mm


@dataclass(frozen=True)
class _Stream:
    """What an image topic must hold: its encoding and the numpy layout of one pixel."""

    topic: str
    info_topic: str
    encoding: str
    dtype: str  # little-endian numpy dtype of one channel
    channels: int
    name: str  # "depth" or "color", as iter_images labels its images
    frame_id: str = ""  # header.frame_id written (librealsense leaves it empty)

    def shape(self, intrinsics: CameraIntrinsics) -> tuple[int, ...]:
        return (intrinsics.height, intrinsics.width) + ((self.channels,) if self.channels > 1 else ())


DEPTH = _Stream(DEPTH_TOPIC, DEPTH_INFO_TOPIC, "16UC1", "<u2", 1, "depth")
COLOR = _Stream(COLOR_TOPIC, COLOR_INFO_TOPIC, "rgb8", "u1", 3, "color")


@dataclass(frozen=True)
class BagLayout:
    """The topics of one camera in a bag: its depth and color streams, and the optional depth-units topic."""

    depth: _Stream
    color: _Stream
    units_topic: str | None  # std_msgs/Float32 meters per depth unit; None: the bag has none


@dataclass(frozen=True)
class BagCodec:
    """How a bag storage serialises messages: ROS1's format, or ROS 2's CDR."""

    expected: str  # what the bag is read as, for error messages
    library_errors: tuple[type[Exception], ...]  # what its reader raises on damaged bytes
    deserialize: Callable[[Typestore, bytes, str], object]
    image_header: Callable[[bytes | memoryview], _ImageHeader]
    intrinsics_field: str  # CameraInfo's 3x3 matrix: "K" in ROS1, "k" in ROS 2


LIBREALSENSE_LAYOUT = BagLayout(DEPTH, COLOR, DEPTH_UNITS_TOPIC)


_CHUNK_COMPRESSION = {"lz4": Writer.CompressionFormat.LZ4, "bz2": Writer.CompressionFormat.BZ2}


class RealSenseBagWriter(AtomicWriter):
    """Writes depth and color frames to a RealSense-layout bag under a temporary name, renamed at close.

    Subclasses write other storages of the same frames through ``layout``, ``_write`` and ``_camera_info``.
    """

    layout = LIBREALSENSE_LAYOUT
    info_arrays = ("D", "K", "R", "P")  # CameraInfo's distortion and matrices as ROS1 names them
    header_seq = True

    def __init__(
        self,
        path: Path,
        intrinsics: CameraIntrinsics,
        stack: ExitStack,
        bag: Writer | Rosbag2Writer,
        typestore: Typestore,
    ):
        self.path = path
        self.intrinsics = intrinsics
        self.frames = 0
        self._stack = stack
        self._bag = bag
        self._typestore = typestore
        self._connections: dict[str, Connection] = {}
        self._last_t_s: float | None = None

    @classmethod
    def create(
        cls,
        path: str | Path,
        intrinsics: CameraIntrinsics,
        depth_scale_m: float = DEFAULT_DEPTH_SCALE_M,
        compression: Literal["lz4", "bz2"] | None = "lz4",
    ) -> RealSenseBagWriter:
        """Start a bag at ``path``; camera_info for both streams and the depth scale are written once here.

        ``compression``: ROS1 chunk compression. lz4 is fast; bz2 halves noisy depth again at ~0.1 s per
        640x480 frame (the shipped samples use it to stay small).
        """
        path = Path(path)
        if not (np.isfinite(depth_scale_m) and depth_scale_m > 0):
            raise FormatError(path, "depth_scale_m", f"{depth_scale_m!r}", "a positive number of meters")
        if compression not in _CHUNK_COMPRESSION and compression is not None:
            raise FormatError(path, "compression", f"{compression!r}", "'lz4', 'bz2' or None")
        stack = ExitStack()
        tmp = stack.enter_context(atomic_path(path))
        bag = Writer(tmp)
        if compression is not None:
            bag.set_compression(_CHUNK_COMPRESSION[compression])
        stack.enter_context(bag)
        writer = cls(path, intrinsics, stack, bag, get_typestore(Stores.ROS1_NOETIC))
        for topic, msgtype in (
            (DEPTH_INFO_TOPIC, INFO_TYPE),
            (COLOR_INFO_TOPIC, INFO_TYPE),
            (DEPTH_UNITS_TOPIC, FLOAT_TYPE),
            (DEPTH_TOPIC, IMAGE_TYPE),
            (COLOR_TOPIC, IMAGE_TYPE),
        ):
            writer._connections[topic] = bag.add_connection(topic, msgtype, typestore=writer._typestore)
        for stream in (DEPTH, COLOR):
            writer._write(stream.info_topic, 0, writer._camera_info(stream))
        writer._write(DEPTH_UNITS_TOPIC, 0, writer._typestore.types[FLOAT_TYPE](data=float(depth_scale_m)))
        return writer

    def add_frame(self, t_s: float, depth_mm: npt.NDArray[np.uint16], color: npt.NDArray[np.uint8]) -> None:
        """Append one depth image (H, W) uint16 in depth units and one color image (H, W, 3) uint8 RGB at ``t_s``."""
        where = f"frame {self.frames}"
        if not (np.isfinite(t_s) and t_s >= 0):
            raise FormatError(self.path, f"{where}, t_s", f"{t_s!r}", "a finite time >= 0 s (ROS time)")
        if self._last_t_s is not None and not t_s > self._last_t_s:
            raise FormatError(
                self.path, f"{where}, t_s", f"{float(t_s)!r} after {self._last_t_s!r}", "increasing time"
            )
        depth, color_stream = self.layout.depth, self.layout.color
        for name, image, stream in (("depth_mm", depth_mm, depth), ("color", color, color_stream)):
            expected = stream.shape(self.intrinsics)
            if np.shape(image) != expected or np.asarray(image).dtype != np.dtype(stream.dtype):
                found = f"{np.asarray(image).dtype.name} {np.shape(image)}"
                raise FormatError(
                    self.path,
                    f"{where}, {name}",
                    found,
                    f"{np.dtype(stream.dtype).name} {expected} (camera_info)",
                )
        stamp_ns = round(t_s * NS_PER_S)
        for image, stream in ((depth_mm, depth), (color, color_stream)):
            self._write(stream.topic, stamp_ns, self._image(stream, stamp_ns, np.asarray(image)))
        self._last_t_s = float(t_s)
        self.frames += 1

    def close(self) -> None:
        """Write the bag's index and rename it into place."""
        self._stack.close()
        logger.info("wrote %d RealSense frames to %s", self.frames, self.path)

    def _write(self, topic: str, stamp_ns: int, message: object) -> None:
        raw = self._typestore.serialize_ros1(message, self._connections[topic].msgtype)
        self._bag.write(self._connections[topic], stamp_ns, raw)

    def _header(self, seq: int, stamp_ns: int, frame_id: str) -> object:
        return ros_header(self._typestore, stamp_ns, frame_id, seq if self.header_seq else None)

    def _camera_info(self, stream: _Stream, stamp_ns: int = 0) -> object:
        k = self.intrinsics
        types = self._typestore.types
        roi = types["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return types[INFO_TYPE](
            header=self._header(0, stamp_ns, stream.frame_id),
            height=k.height,
            width=k.width,
            distortion_model="plumb_bob",
            **dict(
                zip(
                    self.info_arrays,
                    (
                        np.zeros(5),
                        np.array([k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
                        np.eye(3).ravel(),
                        np.array([k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
                    ),
                    strict=True,
                )
            ),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def _image(self, stream: _Stream, stamp_ns: int, image: np.ndarray) -> object:
        data = np.ascontiguousarray(image, dtype=stream.dtype).view(np.uint8).reshape(-1)
        return self._typestore.types[IMAGE_TYPE](
            header=self._header(self.frames, stamp_ns, stream.frame_id),
            height=image.shape[0],
            width=image.shape[1],
            encoding=stream.encoding,
            is_bigendian=0,
            step=image.shape[1] * stream.channels * np.dtype(stream.dtype).itemsize,
            data=data,
        )


class RealSenseBag:
    """An open RealSense bag whose headers were checked; images are read lazily, one message at a time.

    Build it with ``open_realsense_bag``; use as a context manager or call ``close()``.
    """

    def __init__(
        self,
        path: Path,
        reader: Reader | Rosbag2Reader,
        typestore: Typestore,
        layout: BagLayout = LIBREALSENSE_LAYOUT,
        codec: BagCodec | None = None,
    ):
        self.path = path
        self._reader = reader
        self._typestore = typestore
        self._layout = layout
        self._codec = ROS1_CODEC if codec is None else codec
        self._connections = {c.topic: c for c in reader.connections}
        for stream in (layout.depth, layout.color):
            self._require_topic(stream.topic, IMAGE_TYPE)
            self._require_topic(stream.info_topic, INFO_TYPE)
        self.intrinsics = self._read_intrinsics(layout.depth.info_topic)  # depth stream's
        self.color_intrinsics = self._read_intrinsics(layout.color.info_topic)
        self.depth_scale_m = self._read_depth_scale()  # meters per depth unit
        stamps = self._scan()
        self.depth_stamps_s = stamps[layout.depth.topic]  # (N,) s, camera clock
        self.color_stamps_s = stamps[layout.color.topic]  # (M,) s, camera clock

    def iter_depth(
        self, indices: Iterable[int] | None = None
    ) -> Iterator[tuple[float, npt.NDArray[np.uint16]]]:
        """Yield ``(t_s, depth)`` with depth (H, W) uint16 in depth units (x depth_scale_m for meters), read-only.

        With ``indices``, only those messages are deserialised; they come in stream order.
        """
        for _, _, t_s, image in self.iter_images(indices, ()):
            yield t_s, image

    def iter_color(
        self, indices: Iterable[int] | None = None
    ) -> Iterator[tuple[float, npt.NDArray[np.uint8]]]:
        """Yield ``(t_s, color)`` with color (H, W, 3) uint8 RGB, read-only; ``indices`` as in ``iter_depth``."""
        for _, _, t_s, image in self.iter_images((), indices):
            yield t_s, image

    def iter_images(
        self, depth_indices: Iterable[int] | None = None, color_indices: Iterable[int] | None = None
    ) -> Iterator[tuple[str, int, float, np.ndarray]]:
        """Yield ``("depth" | "color", index, t_s, image)`` for the wanted messages of both streams in
        one pass over the bag, in file (time) order; ``None`` wants every message of that stream.

        Images are read-only views of the message bytes: nothing is deserialised or copied.
        """
        depth, color = self._layout.depth, self._layout.color
        streams = {
            depth.topic: (depth, self.intrinsics, self.depth_stamps_s, depth_indices),
            color.topic: (color, self.color_intrinsics, self.color_stamps_s, color_indices),
        }
        wanted = {}
        for topic, (_, _, stamps_s, indices) in streams.items():
            count = len(stamps_s)
            wanted[topic] = range(count) if indices is None else sorted(_checked_indices(indices, count))
        topics = [self._connections[t] for t in streams if wanted[t]]
        if not topics:  # rosbags reads every connection when given none
            return
        for connection, i, raw in self._wanted_messages(topics, wanted):
            stream, intrinsics, stamps_s, _ = streams[connection.topic]
            offset = self._codec.image_header(raw).data_offset
            image = np.frombuffer(
                raw, dtype=stream.dtype, count=int(np.prod(stream.shape(intrinsics))), offset=offset
            )
            yield stream.name, i, float(stamps_s[i]), image.reshape(stream.shape(intrinsics))

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _decoding(self, field: str | None = None) -> contextlib.AbstractContextManager[None]:
        return decoding(self.path, self._codec.expected, field, self._codec.library_errors)

    def _messages(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """``(connection, timestamp, raw)`` in file order; damage inside a compressed chunk is a FormatError."""
        with self._decoding():
            yield from self._reader.messages(connections)

    def _wanted_messages(
        self, connections: list[Connection], wanted: dict[str, Sequence[int]]
    ) -> Iterator[tuple[Connection, int, bytes]]:
        """``(connection, index in its topic, raw)`` of the ``wanted`` messages (topic -> increasing indices),
        in file order; damage inside a compressed chunk is a FormatError."""
        if isinstance(self._reader, Reader):
            with self._decoding():
                yield from self._indexed_messages(connections, wanted)
            return
        # rosbag2 storages read message by message: filter the pass, and end it after the last wanted one.
        chosen = {c.topic: frozenset(wanted[c.topic]) for c in connections}
        ends = {c.topic: max(wanted[c.topic]) + 1 for c in connections}
        counts = dict.fromkeys(chosen, 0)
        for connection, _, raw in self._messages(connections):
            topic = connection.topic
            i = counts[topic]
            counts[topic] += 1
            if i in chosen[topic]:
                yield connection, i, raw
            if all(counts[t] >= ends[t] for t in counts):
                return

    def _indexed_messages(
        self, connections: list[Connection], wanted: dict[str, Sequence[int]]
    ) -> Iterator[tuple[Connection, int, bytes]]:
        """The wanted messages of a ROS1 bag, reading only the chunks that hold one.

        rosbags reads and decompresses a chunk when its iteration reaches one of the chunk's index
        entries, and takes those entries from ``Reader.indexes`` as the iteration starts; given the
        wanted entries alone, it skips every other chunk (two thirds of a 30 Hz camera's images for
        the 10 Hz dataset clock). Their merged order is rosbags' own: entries sort by (time, chunk, offset).
        """
        reader = self._reader
        full = reader.indexes
        entries = {c.id: [full[c.id][i] for i in wanted[c.topic]] for c in connections}
        order = heapq.merge(
            *[[(entry, i) for entry, i in zip(entries[c.id], wanted[c.topic])] for c in connections]
        )
        reader.indexes = {**full, **entries}
        try:
            messages = reader.messages(connections)
            first = next(messages, None)  # the generator has read reader.indexes
        finally:
            reader.indexes = full
        if first is None:
            return
        for (connection, timestamp, raw), (entry, i) in zip(itertools.chain([first], messages), order):
            assert timestamp == entry.time
            yield connection, i, raw

    def _require_topic(self, topic: str, msgtype: str) -> Connection:
        return require_topic(self.path, self._connections, topic, msgtype, "a RealSense bag")

    def _first(self, topic: str, msgtype: str) -> object:
        _, _, raw = next(self._messages([self._connections[topic]]))
        with self._decoding(f'topic "{topic}"'):
            return self._codec.deserialize(self._typestore, raw, msgtype)

    def _read_intrinsics(self, topic: str) -> CameraIntrinsics:
        info = self._first(topic, INFO_TYPE)
        k = [float(v) for v in getattr(info, self._codec.intrinsics_field)]
        width, height = int(info.width), int(info.height)
        checks = {
            "width": width >= 1,
            "height": height >= 1,
            "fx": np.isfinite(k[0]) and k[0] > 0,
            "fy": np.isfinite(k[4]) and k[4] > 0,
            "cx": np.isfinite(k[2]),
            "cy": np.isfinite(k[5]),
        }
        values = {"width": width, "height": height, "fx": k[0], "fy": k[4], "cx": k[2], "cy": k[5]}
        wrong = [name for name, ok in checks.items() if not ok]
        if wrong:  # only the faulty fields: a whole intrinsics repr hides which one it is
            found = ", ".join(f"{name} {values[name]!r}" for name in wrong)
            raise FormatError(self.path, f'topic "{topic}"', found, "a positive image size and focal lengths")
        return CameraIntrinsics(width=width, height=height, fx=k[0], fy=k[4], cx=k[2], cy=k[5])

    def _read_depth_scale(self) -> float:
        units = self._layout.units_topic
        if units is None or units not in self._connections:
            return DEFAULT_DEPTH_SCALE_M
        scale = float(self._first(self._require_topic(units, FLOAT_TYPE).topic, FLOAT_TYPE).data)
        if not (np.isfinite(scale) and scale > 0):
            raise FormatError(
                self.path,
                f'topic "{units}"',
                f"{scale!r}",
                "a positive number of meters per depth unit",
            )
        return scale

    def _scan(self) -> dict[str, npt.NDArray[np.float64]]:
        """Check every image's encoding and size against camera_info in one pass over both streams,
        reading only the message headers; return each stream's (N,) header stamps in s."""
        checks = {}
        for stream, intrinsics in (
            (self._layout.depth, self.intrinsics),
            (self._layout.color, self.color_intrinsics),
        ):
            step = intrinsics.width * stream.channels * np.dtype(stream.dtype).itemsize
            checks[stream.topic] = (
                stream,
                (stream.encoding, intrinsics.height, intrinsics.width, step, step * intrinsics.height, 0),
            )
        stamps_ns: dict[str, list[int]] = {topic: [] for topic in checks}
        for connection, _, raw in self._messages([self._connections[t] for t in checks]):
            stream, expected = checks[connection.topic]
            i = len(stamps_ns[connection.topic])
            with self._decoding(message_locator(stream.topic)(i)):
                header = self._codec.image_header(raw)
            found = (
                header.encoding,
                header.height,
                header.width,
                header.step,
                header.data_length,
                header.is_bigendian,
            )
            if found[0] != expected[0]:
                raise FormatError(
                    self.path, message_locator(stream.topic)(i), f'encoding "{found[0]}"', f'"{expected[0]}"'
                )
            if found != expected:
                raise FormatError(
                    self.path,
                    message_locator(stream.topic)(i),
                    f"{found[2]}x{found[1]} image, step {found[3]}, {found[4]} bytes, big-endian {found[5]}",
                    f"{expected[2]}x{expected[1]}, step {expected[3]}, {expected[4]} bytes, little-endian (camera_info)",
                )
            stamps_ns[connection.topic].append(header.stamp_ns)
        result = {}
        for topic, values in stamps_ns.items():
            stamps = np.array(values, dtype=np.int64)
            # In integer ns: exact, unlike float seconds.
            check_increasing(self.path, stamps, "header.stamp (ns)", message_locator(topic))
            result[topic] = stamps / NS_PER_S
        return result


@dataclass(frozen=True)
class _ImageHeader:
    """The fields of a serialised sensor_msgs/Image that come before its pixels."""

    stamp_ns: int
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data_length: int
    data_offset: int  # byte offset of the pixels in the message


def _image_header(raw: bytes | memoryview) -> _ImageHeader:
    """Parse a ROS1 sensor_msgs/Image's header fields without copying its pixels (ROS1 serialisation:
    little-endian, strings and arrays prefixed by a uint32 length)."""
    _, sec, nsec, frame_id_length = struct.unpack_from("<IIII", raw, 0)
    offset = 16 + frame_id_length
    height, width, encoding_length = struct.unpack_from("<III", raw, offset)
    offset += 12
    encoding = bytes(raw[offset : offset + encoding_length]).decode("ascii", errors="replace")
    offset += encoding_length
    is_bigendian, step, data_length = struct.unpack_from("<BII", raw, offset)
    return _ImageHeader(
        sec * NS_PER_S + nsec, height, width, encoding, is_bigendian, step, data_length, offset + 9
    )


def _deserialize_ros1(typestore: Typestore, raw: bytes, msgtype: str) -> object:
    return typestore.deserialize_ros1(raw, msgtype)


ROS1_CODEC = BagCodec(
    "a ROS1 bag whose chunks decompress and messages parse",
    (ReaderError,),
    _deserialize_ros1,
    _image_header,
    "K",
)


def open_realsense_bag(path: str | Path) -> RealSenseBag:
    """Open a RealSense bag, checking its topics, camera_info, depth scale and every image header and stamp."""
    path = Path(path)
    if path.stat().st_size == 0:
        raise FormatError(path, None, "file is empty", "a ROS1 bag")
    reader = Reader(path)
    try:
        with decoding(path, "an indexed ROS1 bag v2.0"):
            reader.open()
    except ReaderError as error:
        raise FormatError(
            path, None, f"not a readable ROS1 bag ({error})", "an indexed ROS1 bag v2.0"
        ) from None
    try:
        bag = RealSenseBag(path, reader, get_typestore(Stores.ROS1_NOETIC))
    except BaseException:
        reader.close()
        raise
    logger.info(
        "opened %s: %d depth, %d color frames", path, len(bag.depth_stamps_s), len(bag.color_stamps_s)
    )
    return bag


def _checked_indices(indices: Iterable[int], count: int) -> frozenset[int]:
    wanted = frozenset(int(i) for i in indices)
    outside: Sequence[int] = sorted(i for i in wanted if not 0 <= i < count)
    if outside:
        raise IndexError(f"message index {outside[0]} outside 0..{count - 1}")
    return wanted
