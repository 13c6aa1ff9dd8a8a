"""One MCAP file per recording session, in Foxglove's well-known schemas, readable by Foxglove and Rerun.

Example::

    with SessionMcapWriter.create("session.mcap", metadata={"rig": {"yaml": rig_text}}) as mcap:
        mcap.write_point_cloud("/global_cloud", t_ns, "base", positions, rgb=colours)
        mcap.write_json("/joint_positions", t_ns, "transdex.JointPositions", schema, {"positions_rad": q})
    summary = summarize_mcap("session.mcap")

Protobuf channels carry foxglove.PointCloud, RawImage, CompressedImage, CameraCalibration and
FrameTransforms; everything else is JSON with a JSON Schema per channel. docs/formats/mcap.md lists
topics, frames and units.
"""

from __future__ import annotations

import contextlib
import json
import logging
import struct
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import jsonschema_rs
import numpy as np
import numpy.typing as npt
import zstandard
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message as ProtobufMessage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from formats.atomic import atomic_path
from formats.errors import ConfigError, FormatError

logger = logging.getLogger(__name__)

TF_TOPIC = "/tf"  # Foxglove's and ROS's name for the transform tree
PROFILE = ""  # no ROS profile: messages are protobuf and JSON
LIBRARY = "transdex formats.mcap_session v1"  # fixed, so the same inputs give the same bytes
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024  # a 640x480 rgb8 frame is 0.9 MiB: a few frames per chunk

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}
# Encodings Foxglove's RawImage documents (foxglove.RawImage `data`), with the numpy array each one takes.
# 32FC3 is not among them, so a 3-channel float image goes out as three 32FC1 images (write_force_image).
_RAW_ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    "16UC1": (np.dtype(np.uint16), 1),
    "mono8": (np.dtype(np.uint8), 1),
    "rgb8": (np.dtype(np.uint8), 3),
    "32FC1": (np.dtype(np.float32), 1),
}
_FORCE_AXES = ("fx", "fy", "fz")
_COMPRESSED_MAGIC = {"png": b"\x89PNG\r\n\x1a\n", "jpeg": b"\xff\xd8\xff"}
_DISTORTION_SIZES = {"plumb_bob": 5, "rational_polynomial": 8, "kannala_brandt": 4}
_CLOUD_FIELDS = ("x", "y", "z", "red", "green", "blue", "alpha")
_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc


@dataclass(frozen=True)
class McapSummary:
    """What an MCAP file holds, read from its summary and checked against its data."""

    channels: dict[str, tuple[str, int]]  # topic -> (schema name, message count)
    start_ns: int  # earliest message log time, ns (0 for a file without messages)
    end_ns: int  # latest message log time, ns
    metadata: tuple[str, ...]  # names of the Metadata records, in file order


def _passes(validator: jsonschema_rs.Draft202012Validator, message: Mapping[str, Any]) -> bool:
    """Whether jsonschema-rs passes ``message``; False for what it cannot read or judges stricter than
    jsonschema (numpy scalars, NaN), which then decides."""
    try:
        return validator.is_valid(message)
    except ValueError:
        return False


@dataclass(frozen=True)
class _Channel:
    channel_id: int
    schema_name: str
    schema_data: bytes
    validator: jsonschema.Draft202012Validator | None  # JSON channels only: the one that words errors
    fast_validator: jsonschema_rs.Draft202012Validator | None  # ... and the one that passes messages


class SessionMcapWriter:
    """Writes one session's messages into a chunked, indexed, CRC-checked MCAP file; open with ``create``."""

    def __init__(self, path: Path, writer: Writer):
        self.path = path
        self._writer = writer
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, _Channel] = {}
        self._last_time_ns: dict[str, int] = {}
        self._counts: dict[str, int] = {}

    @classmethod
    @contextlib.contextmanager
    def create(
        cls,
        path: str | Path,
        *,
        metadata: Mapping[str, Mapping[str, str]],
        compression: str = "zstd",
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> Iterator[SessionMcapWriter]:
        """Open ``path`` for writing; it appears, complete, when the block ends, and not at all on an error.

        ``metadata`` maps a record name (e.g. "rig", "manifest") to string key-value pairs, written as
        MCAP Metadata records sorted by name and key.
        """
        if compression not in _COMPRESSION:
            raise ConfigError("compression", f"{compression!r}, expected one of {sorted(_COMPRESSION)}")
        if chunk_size <= 0:
            raise ConfigError("chunk_size", f"{chunk_size}, expected a positive number of bytes")
        path = Path(path)
        records = _checked_metadata(path, metadata)
        with atomic_path(path) as tmp, open(tmp, "wb") as stream:
            writer = Writer(
                stream,
                chunk_size=chunk_size,
                compression=_COMPRESSION[compression],
                enable_crcs=True,
                enable_data_crcs=True,
            )
            writer.start(profile=PROFILE, library=LIBRARY)
            for name, data in records:
                writer.add_metadata(name, data)
            session = cls(path, writer)
            yield session
            writer.finish()
            total = sum(session._counts.values())
            logger.info("wrote %s: %d messages on %d topics", path.name, total, len(session._counts))

    def write_point_cloud(
        self,
        topic: str,
        log_time_ns: int,
        frame_id: str,
        positions: npt.NDArray[np.float32],
        *,
        rgb: npt.NDArray[np.uint8] | None = None,
        scalars: Mapping[str, npt.NDArray[np.float32]] | None = None,
    ) -> None:
        """Write a foxglove.PointCloud: positions (N, 3) float32 in m in ``frame_id``, optional colours and scalars.

        Each point packs x, y, z (FLOAT32), then red, green, blue, alpha (UINT8, alpha 255) when ``rgb``
        (N, 3) uint8 is given, then one FLOAT32 per scalar (each (N,) float32), in sorted name order.
        """
        _check_array(self.path, topic, "positions", positions, np.float32, ("N", 3))
        n = positions.shape[0]
        names = ["x", "y", "z"]
        formats = ["<f4", "<f4", "<f4"]
        types = [PackedElementField.FLOAT32] * 3
        columns: list[npt.NDArray[Any]] = [positions[:, 0], positions[:, 1], positions[:, 2]]
        if rgb is not None:
            _check_array(self.path, topic, "rgb", rgb, np.uint8, (n, 3))
            names += ["red", "green", "blue", "alpha"]
            formats += ["u1"] * 4
            types += [PackedElementField.UINT8] * 4
            columns += [rgb[:, 0], rgb[:, 1], rgb[:, 2], np.full(n, 255, np.uint8)]
        for name in sorted(scalars or {}):
            if not name or name in _CLOUD_FIELDS:
                raise FormatError(
                    self.path, f"{topic} scalars", f"name {name!r}", f"a name other than {_CLOUD_FIELDS}"
                )
            _check_array(self.path, topic, f"scalars[{name!r}]", scalars[name], np.float32, (n,))
            names.append(name)
            formats.append("<f4")
            types.append(PackedElementField.FLOAT32)
            columns.append(scalars[name])
        # Let numpy lay the record out unaligned: x,y,z at 0/4/8, colours at 12-15, so scalars land on 4-byte bounds.
        layout = np.dtype({"names": names, "formats": formats})
        packed = np.zeros(n, dtype=layout)
        for name, column in zip(names, columns):
            packed[name] = column
        fields = [
            PackedElementField(name=name, offset=layout.fields[name][1], type=kind)
            for name, kind in zip(names, types)
        ]
        message = PointCloud(
            timestamp=_timestamp(log_time_ns),
            frame_id=frame_id,
            pose=Pose(
                position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
            ),
            point_stride=layout.itemsize,
            fields=fields,
            data=packed.tobytes(),
        )
        self._write_protobuf(topic, log_time_ns, message)

    def write_raw_image(
        self, topic: str, log_time_ns: int, frame_id: str, image: npt.NDArray[Any], encoding: str
    ) -> None:
        """Write a foxglove.RawImage, rows packed (step = width x channels x bytes per value).

        Encodings: "16UC1" (H, W) uint16 depth in mm, "mono8" (H, W) uint8, "rgb8" (H, W, 3) uint8,
        "32FC1" (H, W) float32. Foxglove has no 32FC3: use ``write_force_image`` for 3-channel floats.
        """
        if encoding not in _RAW_ENCODINGS:
            raise FormatError(
                self.path, f"{topic} encoding", repr(encoding), f"one of {sorted(_RAW_ENCODINGS)}"
            )
        dtype, channels = _RAW_ENCODINGS[encoding]
        shape: tuple[str | int, ...] = ("H", "W") if channels == 1 else ("H", "W", channels)
        _check_array(self.path, topic, "image", image, dtype, shape)
        height, width = image.shape[:2]
        message = RawImage(
            timestamp=_timestamp(log_time_ns),
            frame_id=frame_id,
            width=width,
            height=height,
            encoding=encoding,
            step=width * channels * dtype.itemsize,
            data=np.ascontiguousarray(image, dtype=dtype.newbyteorder("<")).tobytes(),
        )
        self._write_protobuf(topic, log_time_ns, message)

    def write_force_image(
        self, topic: str, log_time_ns: int, frame_id: str, force_image: npt.NDArray[np.float32]
    ) -> None:
        """Write the tactile force image (H, W, 3) float32, Fx Fy Fz in N, as 32FC1 images ``<topic>/fx|fy|fz``."""
        _check_array(self.path, topic, "force_image", force_image, np.float32, ("H", "W", 3))
        for axis, name in enumerate(_FORCE_AXES):
            self.write_raw_image(f"{topic}/{name}", log_time_ns, frame_id, force_image[:, :, axis], "32FC1")

    def write_compressed_image(
        self, topic: str, log_time_ns: int, frame_id: str, data: bytes, format: str
    ) -> None:
        """Write a foxglove.CompressedImage holding PNG or JPEG bytes (``format`` "png" or "jpeg")."""
        if format not in _COMPRESSED_MAGIC:
            raise FormatError(
                self.path, f"{topic} format", repr(format), f"one of {sorted(_COMPRESSED_MAGIC)}"
            )
        if not bytes(data[:8]).startswith(_COMPRESSED_MAGIC[format]):
            raise FormatError(
                self.path, f"{topic} data", f"does not start like a {format} file", f"{format} bytes"
            )
        message = CompressedImage(
            timestamp=_timestamp(log_time_ns), frame_id=frame_id, data=bytes(data), format=format
        )
        self._write_protobuf(topic, log_time_ns, message)

    def write_camera_calibration(
        self,
        topic: str,
        log_time_ns: int,
        frame_id: str,
        width: int,
        height: int,
        K: npt.NDArray[np.floating],
        D: npt.NDArray[np.floating],
        distortion_model: str = "plumb_bob",
    ) -> None:
        """Write a foxglove.CameraCalibration of a monocular camera: K (3, 3) in px, D per ``distortion_model``.

        R is the identity and P = [K | 0], as for any unrectified monocular camera.
        """
        if distortion_model not in _DISTORTION_SIZES:
            raise FormatError(
                self.path,
                f"{topic} distortion_model",
                repr(distortion_model),
                f"one of {sorted(_DISTORTION_SIZES)}",
            )
        if width <= 0 or height <= 0:
            raise FormatError(self.path, f"{topic} size", f"{width}x{height}", "positive width and height")
        _check_array(self.path, topic, "K", K, np.floating, (3, 3))
        _check_array(self.path, topic, "D", D, np.floating, (_DISTORTION_SIZES[distortion_model],))
        K64 = K.astype(np.float64)
        message = CameraCalibration(
            timestamp=_timestamp(log_time_ns),
            frame_id=frame_id,
            width=width,
            height=height,
            distortion_model=distortion_model,
            D=D.astype(np.float64).tolist(),
            K=K64.ravel().tolist(),
            R=np.eye(3).ravel().tolist(),
            P=np.hstack([K64, np.zeros((3, 1))]).ravel().tolist(),
        )
        self._write_protobuf(topic, log_time_ns, message)

    def write_frame_transforms(
        self,
        topic: str,
        log_time_ns: int,
        transforms: Sequence[tuple[str, str, npt.NDArray[np.floating], npt.NDArray[np.floating]]],
    ) -> None:
        """Write a foxglove.FrameTransforms: (parent, child, translation (3,) in m, unit quaternion (4,) xyzw).

        Each transform maps points in ``child`` to ``parent`` (the pose of child in parent, ``parent_from_child``).
        """
        items = []
        for index, (parent, child, translation, quat_xyzw) in enumerate(transforms):
            where = f"transforms[{index}]"
            _check_array(self.path, topic, f"{where} translation", translation, np.floating, (3,))
            _check_array(self.path, topic, f"{where} quat_xyzw", quat_xyzw, np.floating, (4,))
            norm = float(np.linalg.norm(quat_xyzw))
            if abs(norm - 1.0) > 1e-3:
                raise FormatError(
                    self.path, f"{topic} {where} quat_xyzw", f"norm {norm:.6g}", "a unit quaternion"
                )
            tx, ty, tz = (float(v) for v in translation)
            qx, qy, qz, qw = (float(v) for v in quat_xyzw)
            items.append(
                FrameTransform(
                    timestamp=_timestamp(log_time_ns),
                    parent_frame_id=parent,
                    child_frame_id=child,
                    translation=Vector3(x=tx, y=ty, z=tz),
                    rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
                )
            )
        self._write_protobuf(topic, log_time_ns, FrameTransforms(transforms=items))

    def write_json(
        self,
        topic: str,
        log_time_ns: int,
        schema_name: str,
        schema: Mapping[str, Any],
        message: Mapping[str, Any],
    ) -> None:
        """Write ``message`` as JSON on a channel typed by the JSON Schema ``schema`` (draft 2020-12).

        The first message on a topic registers its schema; later ones must pass the same schema, and every
        message is validated against it.
        """
        schema_data = _canonical_json(self.path, f"{topic} schema", schema)
        channel = self._channels.get(topic)
        if channel is None:
            try:
                jsonschema.Draft202012Validator.check_schema(schema)
            except jsonschema.SchemaError as error:
                problem = error.message.splitlines()[0]
                raise FormatError(self.path, f"{topic} schema", problem, "a JSON Schema") from None
            validator = jsonschema.Draft202012Validator(schema)
            channel = self._register(
                topic, schema_name, SchemaEncoding.JSONSchema, schema_data, MessageEncoding.JSON, validator
            )
        self._check_schema(topic, channel, schema_name, schema_data)
        # jsonschema-rs passes a valid message in microseconds where jsonschema takes a millisecond
        # (a fifth of a converting parent's time went there); jsonschema, the reference, words the errors.
        errors = []
        if not _passes(channel.fast_validator, message):
            errors = sorted(
                channel.validator.iter_errors(message), key=lambda e: [str(p) for p in e.absolute_path]
            )
        if errors:
            where = ".".join(str(p) for p in errors[0].absolute_path) or "(top level)"
            raise FormatError(
                self.path, f"{topic} {where}", errors[0].message.splitlines()[0], f"a {schema_name}"
            )
        self._add(topic, channel, log_time_ns, _canonical_json(self.path, f"{topic} message", message))

    def _write_protobuf(self, topic: str, log_time_ns: int, message: ProtobufMessage) -> None:
        name = message.DESCRIPTOR.full_name
        channel = self._channels.get(topic)
        if channel is None:
            data = build_file_descriptor_set(type(message)).SerializeToString(deterministic=True)
            channel = self._register(
                topic, name, SchemaEncoding.Protobuf, data, MessageEncoding.Protobuf, None
            )
        self._check_schema(topic, channel, name, channel.schema_data)
        self._add(topic, channel, log_time_ns, message.SerializeToString(deterministic=True))

    def _register(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        validator: jsonschema.Draft202012Validator | None,
    ) -> _Channel:
        key = (schema_name, schema_encoding, schema_data)
        if key not in self._schemas:
            self._schemas[key] = self._writer.register_schema(schema_name, schema_encoding, schema_data)
        channel_id = self._writer.register_channel(topic, message_encoding, self._schemas[key])
        fast = None if validator is None else jsonschema_rs.Draft202012Validator(validator.schema)
        channel = _Channel(channel_id, schema_name, schema_data, validator, fast)
        self._channels[topic] = channel
        return channel

    def _check_schema(self, topic: str, channel: _Channel, schema_name: str, schema_data: bytes) -> None:
        if schema_name != channel.schema_name or schema_data != channel.schema_data:
            raise FormatError(
                self.path,
                topic,
                f"schema {schema_name} differs from the first one",
                f"{channel.schema_name} throughout",
            )

    def _add(self, topic: str, channel: _Channel, log_time_ns: int, data: bytes) -> None:
        if not isinstance(log_time_ns, (int, np.integer)) or not 0 <= log_time_ns < 2**64:
            raise FormatError(self.path, f"{topic} log_time_ns", repr(log_time_ns), "an int in [0, 2**64)")
        last = self._last_time_ns.get(topic)
        if last is not None and log_time_ns < last:
            # Topics may interleave out of order (the writer's index handles it), one topic may not.
            problem = f"{log_time_ns} after {last}"
            raise FormatError(self.path, f"{topic} log_time_ns", problem, "non-decreasing time per topic")
        self._last_time_ns[topic] = int(log_time_ns)
        sequence = self._counts.get(topic, 0)
        self._counts[topic] = sequence + 1
        self._writer.add_message(channel.channel_id, int(log_time_ns), data, int(log_time_ns), sequence)


def summarize_mcap(path: str | Path) -> McapSummary:
    """Read an MCAP file's summary, checking magic, summary CRC, chunk CRCs and data CRC against the data.

    Raises FormatError (one line) for a truncated or corrupt file.
    """
    path = Path(path)
    with open(path, "rb") as stream:
        size = stream.seek(0, 2)
        stream.seek(max(size - len(_MAGIC), 0))
        if size < 2 * len(_MAGIC) + _FOOTER_SIZE or stream.read() != _MAGIC:
            raise FormatError(path, None, "no closing MCAP magic (truncated?)", "a complete MCAP file")
        try:
            return _summarize(path, stream, size)
        except (McapError, ValueError, struct.error, RuntimeError, zstandard.ZstdError) as error:
            # mcap raises these for short reads, bad records, CRC mismatches (a ValueError) and bad lz4/zstd frames.
            detail = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise FormatError(path, None, f"corrupt MCAP ({detail})", "a readable MCAP file") from None


def _summarize(path: Path, stream: Any, size: int) -> McapSummary:
    stream.seek(size - len(_MAGIC) - _FOOTER_SIZE)
    opcode, _, summary_start, _, summary_crc = struct.unpack("<BQQQI", stream.read(_FOOTER_SIZE))
    if opcode != 0x02 or summary_start == 0:
        raise FormatError(path, "footer", "no summary section", "a summary with statistics and chunk indexes")
    stream.seek(summary_start)
    # The summary CRC covers the summary and offset sections and the footer up to the CRC field itself.
    if summary_crc != 0 and zlib.crc32(stream.read(size - len(_MAGIC) - 4 - summary_start)) != summary_crc:
        raise FormatError(path, "summary", "CRC mismatch", "the CRC stored in the footer")
    stream.seek(0)
    summary = make_reader(stream, validate_crcs=True).get_summary()
    if summary is None or summary.statistics is None:
        raise FormatError(path, "summary", "no statistics record", "statistics in the summary")
    if len(summary.chunk_indexes) != summary.statistics.chunk_count:
        problem = f"{len(summary.chunk_indexes)} chunk indexes for {summary.statistics.chunk_count} chunks"
        raise FormatError(path, "summary", problem, "one index per chunk")
    stream.seek(0)
    counts: dict[int, int] = {}
    start_ns, end_ns = 2**64, 0
    metadata: list[str] = []
    for record in StreamReader(stream, validate_crcs=True).records:
        if isinstance(record, Message):
            counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            start_ns, end_ns = min(start_ns, record.log_time), max(end_ns, record.log_time)
        elif isinstance(record, Metadata):
            metadata.append(record.name)
    statistics = summary.statistics
    start_ns = min(start_ns, end_ns)  # 0, 0 without messages
    if (statistics.message_start_time, statistics.message_end_time) != (start_ns, end_ns):
        raise FormatError(
            path, "statistics", "time range differs from the messages'", f"[{start_ns}, {end_ns}]"
        )
    channels = {}
    for channel_id, channel in sorted(summary.channels.items()):
        found, stated = counts.get(channel_id, 0), statistics.channel_message_counts.get(channel_id, 0)
        if found != stated:
            raise FormatError(
                path, f"statistics {channel.topic}", f"{stated} messages stated", f"{found} as found"
            )
        schema = summary.schemas.get(channel.schema_id)
        channels[channel.topic] = (schema.name if schema else "", found)
    return McapSummary(channels=channels, start_ns=start_ns, end_ns=end_ns, metadata=tuple(metadata))


def _checked_metadata(
    path: Path, metadata: Mapping[str, Mapping[str, str]]
) -> list[tuple[str, dict[str, str]]]:
    records = []
    for name in sorted(metadata):
        values = metadata[name]
        for key in sorted(values):
            if not isinstance(key, str) or not isinstance(values[key], str):
                raise FormatError(
                    path, f"metadata {name}.{key}", type(values[key]).__name__, "str keys and values"
                )
        records.append((name, {key: values[key] for key in sorted(values)}))
    return records


def _check_array(
    path: Path, topic: str, name: str, array: Any, dtype: Any, shape: tuple[str | int, ...]
) -> None:
    """Raise FormatError unless ``array`` is a numpy array of ``dtype`` (or kind) and ``shape`` (str = any size)."""
    where = f"{topic} {name}"
    if not isinstance(array, np.ndarray):
        raise FormatError(path, where, type(array).__name__, "a numpy array")
    if not np.issubdtype(array.dtype, dtype):
        expected = "float" if dtype is np.floating else np.dtype(dtype).name
        raise FormatError(path, where, f"dtype {array.dtype}", expected)
    wanted = "(" + ", ".join(str(s) for s in shape) + ")"
    if array.ndim != len(shape) or any(isinstance(s, int) and a != s for a, s in zip(array.shape, shape)):
        raise FormatError(path, where, f"shape {tuple(array.shape)}", wanted)


def _timestamp(log_time_ns: int) -> Timestamp:
    seconds, nanos = divmod(int(log_time_ns), 1_000_000_000)
    return Timestamp(seconds=seconds, nanos=nanos)


def _canonical_json(path: Path, where: str, value: Any) -> bytes:
    """UTF-8 JSON with sorted keys and no spaces, so equal values give equal bytes; NaN and inf refused."""
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as error:
        raise FormatError(path, where, str(error).splitlines()[0], "JSON-serialisable values") from None
