"""RealSense recordings as ROS1 bags: depth (16UC1, mm) and color (rgb8) images with their camera_info.

Topics are the ones librealsense writes, so a bag from the RealSense Viewer reads here and ours open there:
depth on ``/device_0/sensor_0/Depth_0/...``, color on ``/device_0/sensor_1/Color_0/...``, and the depth scale
(meters per depth unit) as a ``std_msgs/Float32`` on ``/device_0/sensor_0/option/Depth Units/value``. Image
times are the message ``header.stamp``, seconds on the camera's clock. Bags are read and written with the pure
Python ``rosbags`` package; opening a bag checks every image header, then images are read one at a time.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal, Self

import numpy as np
import numpy.typing as npt
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Reader, ReaderError, Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from formats.atomic import atomic_path
from formats.errors import FormatError
from formats.timeseries import Locate, check_increasing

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
NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one image stream, in pixels (camera_info K, no distortion kept)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class _Stream:
    """What an image topic must hold: its encoding and the numpy layout of one pixel."""

    topic: str
    info_topic: str
    encoding: str
    dtype: str  # little-endian numpy dtype of one channel
    channels: int

    def shape(self, intrinsics: CameraIntrinsics) -> tuple[int, ...]:
        return (intrinsics.height, intrinsics.width) + ((self.channels,) if self.channels > 1 else ())


DEPTH = _Stream(DEPTH_TOPIC, DEPTH_INFO_TOPIC, "16UC1", "<u2", 1)
COLOR = _Stream(COLOR_TOPIC, COLOR_INFO_TOPIC, "rgb8", "u1", 3)


_CHUNK_COMPRESSION = {"lz4": Writer.CompressionFormat.LZ4, "bz2": Writer.CompressionFormat.BZ2}


class RealSenseBagWriter:
    """Writes depth and color frames to a RealSense-layout bag under a temporary name, renamed at close."""

    def __init__(self, path: Path, intrinsics: CameraIntrinsics, stack: ExitStack, bag: Writer, typestore: Typestore):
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
        for topic in (DEPTH_INFO_TOPIC, COLOR_INFO_TOPIC):
            writer._write(topic, 0, writer._camera_info())
        writer._write(DEPTH_UNITS_TOPIC, 0, writer._typestore.types[FLOAT_TYPE](data=float(depth_scale_m)))
        return writer

    def add_frame(self, t_s: float, depth_mm: npt.NDArray[np.uint16], color: npt.NDArray[np.uint8]) -> None:
        """Append one depth image (H, W) uint16 in depth units and one color image (H, W, 3) uint8 RGB at ``t_s``."""
        where = f"frame {self.frames}"
        if not (np.isfinite(t_s) and t_s >= 0):
            raise FormatError(self.path, f"{where}, t_s", f"{t_s!r}", "a finite time >= 0 s (ROS time)")
        if self._last_t_s is not None and not t_s > self._last_t_s:
            raise FormatError(self.path, f"{where}, t_s", f"{float(t_s)!r} after {self._last_t_s!r}", "increasing time")
        for name, image, stream in (("depth_mm", depth_mm, DEPTH), ("color", color, COLOR)):
            expected = stream.shape(self.intrinsics)
            if np.shape(image) != expected or np.asarray(image).dtype != np.dtype(stream.dtype):
                found = f"{np.asarray(image).dtype.name} {np.shape(image)}"
                raise FormatError(
                    self.path, f"{where}, {name}", found, f"{np.dtype(stream.dtype).name} {expected} (camera_info)"
                )
        stamp_ns = round(t_s * NS_PER_S)
        for image, stream in ((depth_mm, DEPTH), (color, COLOR)):
            self._write(stream.topic, stamp_ns, self._image(stream, stamp_ns, np.asarray(image)))
        self._last_t_s = float(t_s)
        self.frames += 1

    def close(self) -> None:
        """Write the bag's index and rename it into place."""
        self._stack.close()
        logger.info("wrote %d RealSense frames to %s", self.frames, self.path)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            # The rosbags writer aborts and atomic_path removes the temporary file: no half-written bag remains.
            self._stack.__exit__(exc_type, exc, tb)

    def _write(self, topic: str, stamp_ns: int, message: object) -> None:
        raw = self._typestore.serialize_ros1(message, self._connections[topic].msgtype)
        self._bag.write(self._connections[topic], stamp_ns, raw)

    def _header(self, seq: int, stamp_ns: int) -> object:
        types = self._typestore.types
        stamp = types["builtin_interfaces/msg/Time"](sec=stamp_ns // NS_PER_S, nanosec=stamp_ns % NS_PER_S)
        return types["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="")

    def _camera_info(self) -> object:
        k = self.intrinsics
        types = self._typestore.types
        roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return types[INFO_TYPE](
            header=self._header(0, 0),
            height=k.height,
            width=k.width,
            distortion_model="plumb_bob",
            D=np.zeros(5),
            K=np.array([k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]),
            R=np.eye(3).ravel(),
            P=np.array([k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def _image(self, stream: _Stream, stamp_ns: int, image: np.ndarray) -> object:
        data = np.ascontiguousarray(image, dtype=stream.dtype).view(np.uint8).reshape(-1)
        return self._typestore.types[IMAGE_TYPE](
            header=self._header(self.frames, stamp_ns),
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

    def __init__(self, path: Path, reader: Reader, typestore: Typestore):
        self.path = path
        self._reader = reader
        self._typestore = typestore
        self._connections = {c.topic: c for c in reader.connections}
        for topic, msgtype in (
            (DEPTH_TOPIC, IMAGE_TYPE),
            (DEPTH_INFO_TOPIC, INFO_TYPE),
            (COLOR_TOPIC, IMAGE_TYPE),
            (COLOR_INFO_TOPIC, INFO_TYPE),
        ):
            self._require_topic(topic, msgtype)
        self.intrinsics = self._read_intrinsics(DEPTH_INFO_TOPIC)  # depth stream's
        self.color_intrinsics = self._read_intrinsics(COLOR_INFO_TOPIC)
        self.depth_scale_m = self._read_depth_scale()  # meters per depth unit
        self.depth_stamps_s = self._scan(DEPTH, self.intrinsics)  # (N,) s, camera clock
        self.color_stamps_s = self._scan(COLOR, self.color_intrinsics)  # (M,) s, camera clock

    def iter_depth(self, indices: Iterable[int] | None = None) -> Iterator[tuple[float, npt.NDArray[np.uint16]]]:
        """Yield ``(t_s, depth)`` with depth (H, W) uint16 in depth units (x depth_scale_m for meters), read-only.

        With ``indices``, only those messages are deserialised; they come in stream order.
        """
        return self._iter(DEPTH, self.intrinsics, self.depth_stamps_s, indices)

    def iter_color(self, indices: Iterable[int] | None = None) -> Iterator[tuple[float, npt.NDArray[np.uint8]]]:
        """Yield ``(t_s, color)`` with color (H, W, 3) uint8 RGB, read-only; ``indices`` as in ``iter_depth``."""
        return self._iter(COLOR, self.color_intrinsics, self.color_stamps_s, indices)

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _require_topic(self, topic: str, msgtype: str) -> Connection:
        connection = self._connections.get(topic)
        if connection is None or connection.msgcount == 0:
            raise FormatError(
                self.path,
                f'topic "{topic}"',
                "missing" if connection is None else "no messages",
                f"a RealSense bag with {msgtype} messages there",
            )
        if connection.msgtype != msgtype:
            raise FormatError(self.path, f'topic "{topic}"', f"message type {connection.msgtype}", msgtype)
        return connection

    def _first(self, topic: str, msgtype: str) -> object:
        _, _, raw = next(self._reader.messages([self._connections[topic]]))
        return self._typestore.deserialize_ros1(raw, msgtype)

    def _read_intrinsics(self, topic: str) -> CameraIntrinsics:
        info = self._first(topic, INFO_TYPE)
        k = [float(v) for v in info.K]
        intrinsics = CameraIntrinsics(
            width=int(info.width), height=int(info.height), fx=k[0], fy=k[4], cx=k[2], cy=k[5]
        )
        if intrinsics.width < 1 or intrinsics.height < 1 or not (np.isfinite(k).all() and k[0] > 0 and k[4] > 0):
            raise FormatError(self.path, f'topic "{topic}"', f"{intrinsics}", "a positive image size and focal lengths")
        return intrinsics

    def _read_depth_scale(self) -> float:
        if DEPTH_UNITS_TOPIC not in self._connections:
            return DEFAULT_DEPTH_SCALE_M
        scale = float(self._first(self._require_topic(DEPTH_UNITS_TOPIC, FLOAT_TYPE).topic, FLOAT_TYPE).data)
        if not (np.isfinite(scale) and scale > 0):
            raise FormatError(
                self.path, f'topic "{DEPTH_UNITS_TOPIC}"', f"{scale!r}", "a positive number of meters per depth unit"
            )
        return scale

    def _scan(self, stream: _Stream, intrinsics: CameraIntrinsics) -> npt.NDArray[np.float64]:
        """Check every image's encoding and size against camera_info; return the (N,) header stamps in s."""
        height, width = intrinsics.height, intrinsics.width
        step = width * stream.channels * np.dtype(stream.dtype).itemsize
        stamps_ns = []
        locate = _message_locator(stream.topic)
        for i, (_, _, raw) in enumerate(self._reader.messages([self._connections[stream.topic]])):
            image = self._typestore.deserialize_ros1(raw, IMAGE_TYPE)
            found = (
                image.encoding,
                int(image.height),
                int(image.width),
                int(image.step),
                len(image.data),
                int(image.is_bigendian),
            )
            expected = (stream.encoding, height, width, step, step * height, 0)
            if found[0] != expected[0]:
                raise FormatError(self.path, locate(i), f'encoding "{image.encoding}"', f'"{stream.encoding}"')
            if found != expected:
                raise FormatError(
                    self.path,
                    locate(i),
                    f"{found[2]}x{found[1]} image, step {found[3]}, {found[4]} bytes, big-endian {found[5]}",
                    f"{width}x{height}, step {step}, {step * height} bytes, little-endian (camera_info)",
                )
            stamps_ns.append(image.header.stamp.sec * NS_PER_S + image.header.stamp.nanosec)
        stamps = np.array(stamps_ns, dtype=np.int64)
        check_increasing(self.path, stamps, "header.stamp (ns)", locate)  # in integer ns: exact, unlike float s
        return stamps / NS_PER_S

    def _iter(
        self,
        stream: _Stream,
        intrinsics: CameraIntrinsics,
        stamps_s: npt.NDArray[np.float64],
        indices: Iterable[int] | None,
    ) -> Iterator[tuple[float, np.ndarray]]:
        wanted = None if indices is None else _checked_indices(indices, len(stamps_s))
        last = len(stamps_s) - 1 if wanted is None else max(wanted, default=-1)
        shape = stream.shape(intrinsics)
        if last < 0:
            return
        for i, (_, _, raw) in enumerate(self._reader.messages([self._connections[stream.topic]])):
            if wanted is None or i in wanted:
                image = self._typestore.deserialize_ros1(raw, IMAGE_TYPE)
                yield float(stamps_s[i]), np.frombuffer(image.data, dtype=stream.dtype).reshape(shape)
            if i == last:
                return


def open_realsense_bag(path: str | Path) -> RealSenseBag:
    """Open a RealSense bag, checking its topics, camera_info, depth scale and every image header and stamp."""
    path = Path(path)
    if path.stat().st_size == 0:
        raise FormatError(path, None, "file is empty", "a ROS1 bag")
    reader = Reader(path)
    try:
        reader.open()
    except ReaderError as error:
        raise FormatError(path, None, f"not a readable ROS1 bag ({error})", "an indexed ROS1 bag v2.0") from None
    try:
        bag = RealSenseBag(path, reader, get_typestore(Stores.ROS1_NOETIC))
    except BaseException:
        reader.close()
        raise
    logger.info("opened %s: %d depth, %d color frames", path, len(bag.depth_stamps_s), len(bag.color_stamps_s))
    return bag


def _message_locator(topic: str) -> Locate:
    def locate(row: int) -> str:
        return f'"{topic}" message {row}'

    return locate


def _checked_indices(indices: Iterable[int], count: int) -> frozenset[int]:
    wanted = frozenset(int(i) for i in indices)
    outside: Sequence[int] = sorted(i for i in wanted if not 0 <= i < count)
    if outside:
        raise IndexError(f"message index {outside[0]} outside 0..{count - 1}")
    return wanted
