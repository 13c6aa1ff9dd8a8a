"""Tests for formats/mcap_session.py: round trip through mcap's own reader, Rerun's checker, errors."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from formats.errors import ConfigError, FormatError
from formats.mcap_session import TF_TOPIC, McapSummary, SessionMcapWriter, summarize_mcap
from transdex import keys

T0_NS = 1_700_000_000_000_000_000
FRAME_NS = 33_333_333
JOINT_SCHEMA = {
    "type": "object",
    "properties": {
        "positions_rad": {"type": "array", "items": {"type": "number"}, "minItems": 23, "maxItems": 23}
    },
    "required": ["positions_rad"],
    "additionalProperties": False,
}
FORCE_SCHEMA = {
    "type": "object",
    "properties": {"forces_n": {"type": "array", "items": {"type": "array"}}},
    "required": ["forces_n"],
}
K = np.array([[615.0, 0.0, 320.5], [0.0, 615.5, 240.25], [0.0, 0.0, 1.0]])
D = np.array([0.1, -0.2, 0.001, 0.002, 0.05])
METADATA = {"rig": {"yaml": "cameras:\n  wrist: {serial: '1'}\n"}, "manifest": {"json": '{"task": "pour"}'}}
RERUN = Path(sys.executable).parent / "rerun"


def _png_1x1() -> bytes:
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    header = struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(b"\x00\xff\x00\x00"))
        + chunk(b"IEND", b"")
    )


def _frames(n: int = 3) -> list[dict]:
    rng = np.random.default_rng(7)
    return [
        {
            "t": T0_NS + i * FRAME_NS,
            "cloud": rng.normal(size=(100, 3)).astype(np.float32),
            "rgb": rng.integers(0, 256, (100, 3), dtype=np.uint8),
            "tactile": rng.normal(size=(50, 3)).astype(np.float32),
            "fz": rng.random(50, dtype=np.float32),
            "depth_mm": rng.integers(0, 4000, (4, 6), dtype=np.uint16),
            "color": rng.integers(0, 256, (4, 6, 3), dtype=np.uint8),
            "force_image": rng.normal(size=(22, 30, 3)).astype(np.float32),
            "q": rng.normal(size=23).tolist(),
        }
        for i in range(n)
    ]


def _write_session(path: Path, frames: list[dict], compression: str = "zstd") -> Path:
    """Every message type; cameras stamped just before/after the cloud, so topics interleave out of order."""
    with SessionMcapWriter.create(path, metadata=METADATA, compression=compression, chunk_size=4096) as mcap:
        for f in frames:
            t = f["t"]
            mcap.write_raw_image(
                "/camera/wrist/depth_mm", t + 2_000_000, "wrist_camera", f["depth_mm"], "16UC1"
            )
            mcap.write_point_cloud(f"/{keys.GLOBAL_CLOUD}", t, "base", f["cloud"], rgb=f["rgb"])
            mcap.write_point_cloud(
                f"/{keys.TACTILE_POINTS}", t, "base", f["tactile"], scalars={"fz": f["fz"]}
            )
            mcap.write_raw_image("/camera/wrist/color", t - 1_000_000, "wrist_camera", f["color"], "rgb8")
            mcap.write_compressed_image("/camera/table/color", t, "table_camera", _png_1x1(), "png")
            mcap.write_camera_calibration("/camera/wrist/calibration", t, "wrist_camera", 6, 4, K, D)
            mcap.write_force_image(f"/{keys.FORCE_IMAGE}", t, "hand", f["force_image"])
            forces = {"forces_n": f["force_image"].tolist()}
            mcap.write_json(f"/{keys.FORCE_IMAGE}/forces", t, "transdex.ForceImage", FORCE_SCHEMA, forces)
            joints = {"positions_rad": f["q"]}
            mcap.write_json(f"/{keys.JOINT_POSITIONS}", t, "transdex.JointPositions", JOINT_SCHEMA, joints)
            mcap.write_frame_transforms(
                TF_TOPIC,
                t,
                [
                    (
                        "base",
                        "wrist_camera",
                        np.array([0.1, 0.2, 0.5]),
                        np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)]),
                    )
                ],
            )
    return path


@pytest.fixture
def frames() -> list[dict]:
    return _frames()


@pytest.fixture
def session(tmp_path: Path, frames: list[dict]) -> Path:
    return _write_session(tmp_path / "session.mcap", frames)


class _JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding: str, schema):
        return json.loads if message_encoding == "json" else None


def _decoded(path: Path) -> dict[str, list]:
    """Topic -> (message record, decoded message) in log-time order, read with mcap's own reader and CRC checks."""
    by_topic: dict[str, list] = {}
    with open(path, "rb") as stream:
        reader = make_reader(
            stream, validate_crcs=True, decoder_factories=[DecoderFactory(), _JsonDecoderFactory()]
        )
        for _, channel, message, decoded in reader.iter_decoded_messages():
            by_topic.setdefault(channel.topic, []).append((message, decoded))
    return by_topic


def _cloud_columns(cloud) -> dict[str, np.ndarray]:
    kinds = {1: "u1", 7: "<f4"}
    layout = np.dtype(
        {
            "names": [f.name for f in cloud.fields],
            "formats": [kinds[f.type] for f in cloud.fields],
            "offsets": [f.offset for f in cloud.fields],
            "itemsize": cloud.point_stride,
        }
    )
    points = np.frombuffer(cloud.data, dtype=layout)
    return {name: points[name] for name in layout.names}


def test_point_clouds_round_trip_bytewise(session: Path, frames: list[dict]):
    decoded = _decoded(session)
    for (_, cloud), f in zip(decoded[f"/{keys.GLOBAL_CLOUD}"], frames):
        assert [(x.name, x.offset) for x in cloud.fields] == [
            ("x", 0),
            ("y", 4),
            ("z", 8),
            ("red", 12),
            ("green", 13),
            ("blue", 14),
            ("alpha", 15),
        ]
        assert cloud.point_stride == 16 and len(cloud.data) == 16 * 100 and cloud.frame_id == "base"
        columns = _cloud_columns(cloud)
        assert np.stack([columns["x"], columns["y"], columns["z"]], 1).tobytes() == f["cloud"].tobytes()
        assert np.array_equal(np.stack([columns["red"], columns["green"], columns["blue"]], 1), f["rgb"])
        assert (columns["alpha"] == 255).all()
        assert (cloud.pose.orientation.w, cloud.pose.position.x) == (1.0, 0.0)
        assert cloud.timestamp.ToNanoseconds() == f["t"]
    for (_, cloud), f in zip(decoded[f"/{keys.TACTILE_POINTS}"], frames):
        assert cloud.point_stride == 16 and [x.name for x in cloud.fields] == ["x", "y", "z", "fz"]
        assert _cloud_columns(cloud)["fz"].tobytes() == f["fz"].tobytes()


def test_images_calibration_transforms_and_json_round_trip(session: Path, frames: list[dict]):
    decoded = _decoded(session)
    (_, depth), (_, color) = decoded["/camera/wrist/depth_mm"][0], decoded["/camera/wrist/color"][0]
    assert (depth.encoding, depth.width, depth.height, depth.step) == ("16UC1", 6, 4, 12)
    assert depth.data == frames[0]["depth_mm"].astype("<u2").tobytes()
    assert (color.encoding, color.step, color.data) == ("rgb8", 18, frames[0]["color"].tobytes())
    for axis, name in enumerate(("fx", "fy", "fz")):
        _, plane = decoded[f"/{keys.FORCE_IMAGE}/{name}"][0]
        assert (plane.encoding, plane.width, plane.height, plane.step) == ("32FC1", 30, 22, 120)
        assert plane.data == np.ascontiguousarray(frames[0]["force_image"][:, :, axis]).tobytes()
    _, png = decoded["/camera/table/color"][0]
    assert (png.format, png.data) == ("png", _png_1x1())
    _, calibration = decoded["/camera/wrist/calibration"][0]
    assert list(calibration.K) == K.ravel().tolist() and list(calibration.D) == D.tolist()
    assert list(calibration.R) == np.eye(3).ravel().tolist()
    assert list(calibration.P) == [615.0, 0.0, 320.5, 0.0, 0.0, 615.5, 240.25, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert (calibration.distortion_model, calibration.width, calibration.height) == ("plumb_bob", 6, 4)
    _, tf = decoded[TF_TOPIC][0]
    (transform,) = tf.transforms
    assert (transform.parent_frame_id, transform.child_frame_id) == ("base", "wrist_camera")
    assert (transform.translation.x, transform.translation.y, transform.translation.z) == (0.1, 0.2, 0.5)
    assert (transform.rotation.z, transform.rotation.w) == (np.sqrt(0.5), np.sqrt(0.5))
    message, joints = decoded[f"/{keys.JOINT_POSITIONS}"][1]
    assert joints == {"positions_rad": frames[1]["q"]}
    assert message.log_time == message.publish_time == frames[1]["t"] and message.sequence == 1
    _, forces = decoded[f"/{keys.FORCE_IMAGE}/forces"][2]
    assert np.array(forces["forces_n"], dtype=np.float32).tobytes() == frames[2]["force_image"].tobytes()


def test_file_has_chunks_crcs_index_statistics_metadata_and_schemas(session: Path):
    with open(session, "rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert reader.get_header().library == "transdex formats.mcap_session v1"
    assert len(summary.chunk_indexes) > 1  # 4 KiB chunks
    assert all(c.compression == "zstd" and c.message_index_length > 0 for c in summary.chunk_indexes)
    ranges = sorted((c.message_start_time, c.message_end_time) for c in summary.chunk_indexes)
    assert any(
        later[0] < earlier[1] for earlier, later in zip(ranges, ranges[1:])
    )  # interleaved topics overlap
    assert summary.statistics.message_count == 3 * 12 and summary.statistics.chunk_count == len(
        summary.chunk_indexes
    )
    assert metadata == METADATA
    schemas = {s.name: s for s in summary.schemas.values()}
    assert schemas["foxglove.PointCloud"].encoding == "protobuf"  # a FileDescriptorSet, registered once
    assert len([s for s in summary.schemas.values() if s.name == "foxglove.RawImage"]) == 1
    assert json.loads(schemas["transdex.JointPositions"].data) == JOINT_SCHEMA
    assert schemas["transdex.JointPositions"].encoding == "jsonschema"
    data = session.read_bytes()
    assert struct.unpack("<I", data[-12:-8])[0] != 0  # summary CRC in the footer


def test_summarize_mcap(session: Path, frames: list[dict]):
    summary = summarize_mcap(session)
    assert summary.channels[f"/{keys.GLOBAL_CLOUD}"] == ("foxglove.PointCloud", 3)
    assert summary.channels[f"/{keys.JOINT_POSITIONS}"] == ("transdex.JointPositions", 3)
    assert summary.channels[TF_TOPIC] == ("foxglove.FrameTransforms", 3)
    assert len(summary.channels) == 12
    assert summary.start_ns == frames[0]["t"] - 1_000_000  # the colour image, written after later messages
    assert summary.end_ns == frames[-1]["t"] + 2_000_000
    assert summary.metadata == ("manifest", "rig")


def test_session_without_messages_is_valid(tmp_path: Path):
    with SessionMcapWriter.create(tmp_path / "empty.mcap", metadata=METADATA):
        pass
    assert summarize_mcap(tmp_path / "empty.mcap") == McapSummary({}, 0, 0, ("manifest", "rig"))


def test_lz4_compression(tmp_path: Path, frames: list[dict]):
    path = _write_session(tmp_path / "lz4.mcap", frames, compression="lz4")
    with open(path, "rb") as stream:
        assert {c.compression for c in make_reader(stream).get_summary().chunk_indexes} == {"lz4"}
    assert summarize_mcap(path).channels["/camera/wrist/color"] == ("foxglove.RawImage", 3)


@pytest.mark.skipif(not RERUN.exists(), reason="the rerun CLI of rerun-sdk is not installed beside python")
def test_rerun_mcap_check_and_convert(session: Path, tmp_path: Path):
    env = {**os.environ, "RERUN_ANALYTICS": "off"}
    check = subprocess.run(
        [RERUN, "mcap", "check", session], capture_output=True, text=True, env=env, timeout=60
    )
    assert check.returncode == 0, check.stdout + check.stderr
    rows = [
        line.split()
        for line in check.stdout.splitlines()
        if line.split()[:1] in (["ok"], ["warn"], ["error"])
    ]
    assert len(rows) == 12 and all(row[0] == "ok" and row[-1] == "—" for row in rows), check.stdout
    rrd = tmp_path / "session.rrd"
    convert = [RERUN, "mcap", "convert", session, "-o", rrd, "--application-id", "transdex"]
    assert subprocess.run(convert, capture_output=True, env=env, timeout=60).returncode == 0
    assert (
        subprocess.run([RERUN, "rrd", "verify", rrd], capture_output=True, env=env, timeout=60).returncode
        == 0
    )


def test_same_inputs_give_same_bytes(tmp_path: Path, frames: list[dict]):
    first = _write_session(tmp_path / "a.mcap", frames).read_bytes()
    assert _write_session(tmp_path / "b.mcap", frames).read_bytes() == first


def test_error_inside_block_leaves_no_file(tmp_path: Path, frames: list[dict]):
    path = tmp_path / "session.mcap"
    with pytest.raises(RuntimeError, match="recorder crashed"):
        with SessionMcapWriter.create(path, metadata=METADATA) as mcap:
            mcap.write_point_cloud("/global_cloud", T0_NS, "base", frames[0]["cloud"])
            raise RuntimeError("recorder crashed")
    assert list(tmp_path.iterdir()) == []


def test_truncated_file_is_one_line_format_error(session: Path):
    session.write_bytes(session.read_bytes()[:-100])
    with pytest.raises(FormatError) as error:
        summarize_mcap(session)
    assert (
        str(error.value) == "session.mcap: no closing MCAP magic (truncated?), expected a complete MCAP file"
    )


def test_corrupt_chunk_is_one_line_format_error(session: Path):
    data = bytearray(session.read_bytes())
    with open(session, "rb") as stream:
        chunk = make_reader(stream).get_summary().chunk_indexes[0]
    data[chunk.chunk_start_offset + chunk.chunk_length - 20] ^= 0xFF  # inside the compressed records
    session.write_bytes(bytes(data))
    with pytest.raises(FormatError) as error:
        summarize_mcap(session)
    assert str(error.value).startswith("session.mcap: corrupt MCAP (") and "\n" not in str(error.value)


def test_corrupt_summary_is_one_line_format_error(session: Path):
    data = bytearray(session.read_bytes())
    data[-60] ^= 0xFF  # the summary offset section
    session.write_bytes(bytes(data))
    with pytest.raises(FormatError) as error:
        summarize_mcap(session)
    assert str(error.value) == "session.mcap: summary: CRC mismatch, expected the CRC stored in the footer"


def _cloud(n: int = 4) -> np.ndarray:
    return np.zeros((n, 3), np.float32)


REJECTIONS = [
    (
        lambda m: m.write_point_cloud("/global_cloud", 0, "base", np.zeros((4, 2), np.float32)),
        "/global_cloud positions: shape (4, 2), expected (N, 3)",
    ),
    (
        lambda m: m.write_point_cloud("/global_cloud", 0, "base", np.zeros((4, 3))),
        "/global_cloud positions: dtype float64, expected float32",
    ),
    (
        lambda m: m.write_point_cloud("/global_cloud", 0, "base", _cloud(), rgb=np.zeros((3, 3), np.uint8)),
        "/global_cloud rgb: shape (3, 3), expected (4, 3)",
    ),
    (
        lambda m: m.write_point_cloud(
            "/tactile_points", 0, "base", _cloud(), scalars={"red": np.zeros(4, np.float32)}
        ),
        "/tactile_points scalars: name 'red', expected a name other than "
        "('x', 'y', 'z', 'red', 'green', 'blue', 'alpha')",
    ),
    (
        lambda m: m.write_raw_image("/force_image", 0, "hand", np.zeros((22, 30, 3), np.float32), "32FC3"),
        "/force_image encoding: '32FC3', expected one of ['16UC1', '32FC1', 'mono8', 'rgb8']",
    ),
    (
        lambda m: m.write_raw_image(
            "/camera/wrist/depth_mm", 0, "wrist", np.zeros((4, 6), np.int32), "16UC1"
        ),
        "/camera/wrist/depth_mm image: dtype int32, expected uint16",
    ),
    (
        lambda m: m.write_compressed_image("/camera/table/color", 0, "table", _png_1x1(), "jpeg"),
        "/camera/table/color data: does not start like a jpeg file, expected jpeg bytes",
    ),
    (
        lambda m: m.write_camera_calibration("/camera/wrist/calibration", 0, "wrist", 6, 4, K, np.zeros(4)),
        "/camera/wrist/calibration D: shape (4,), expected (5)",
    ),
    (
        lambda m: m.write_frame_transforms(
            TF_TOPIC, 0, [("base", "wrist", np.zeros(3), np.array([0.0, 0, 0, 2]))]
        ),
        "/tf transforms[0] quat_xyzw: norm 2, expected a unit quaternion",
    ),
    (
        lambda m: [m.write_point_cloud("/global_cloud", t, "base", _cloud()) for t in (10, 5)],
        "/global_cloud log_time_ns: 5 after 10, expected non-decreasing time per topic",
    ),
    (
        lambda m: m.write_point_cloud("/global_cloud", -1, "base", _cloud()),
        "/global_cloud log_time_ns: -1, expected an int in [0, 2**64)",
    ),
    (
        lambda m: m.write_json(
            "/joint_positions", 0, "transdex.JointPositions", JOINT_SCHEMA, {"positions_rad": [0]}
        ),
        "/joint_positions positions_rad: [0] is too short, expected a transdex.JointPositions",
    ),
    (
        lambda m: m.write_json(
            "/glove", 0, "transdex.Glove", {"type": "object"}, {"angle_deg": float("nan")}
        ),
        "/glove message: Out of range float values are not JSON compliant, expected JSON-serialisable values",
    ),
    (
        lambda m: m.write_json("/glove", 0, "transdex.Glove", {"type": 3}, {}),
        "/glove schema: 3 is not valid under any of the given schemas, expected a JSON Schema",
    ),
    (
        lambda m: [
            m.write_json("/mocap", 0, "transdex.Mocap", s, {})
            for s in ({"type": "object"}, {"type": "array"})
        ],
        "/mocap: schema transdex.Mocap differs from the first one, expected transdex.Mocap throughout",
    ),
    (
        lambda m: [m.write_point_cloud("/tf", 0, "base", _cloud()), m.write_frame_transforms("/tf", 0, [])],
        "/tf: schema foxglove.FrameTransforms differs from the first one, expected foxglove.PointCloud throughout",
    ),
]


@pytest.mark.parametrize(("write", "message"), REJECTIONS, ids=[message for _, message in REJECTIONS])
def test_rejected_input_is_one_line_format_error_and_leaves_no_file(tmp_path: Path, write, message: str):
    path = tmp_path / "session.mcap"
    with pytest.raises(FormatError) as error:
        with SessionMcapWriter.create(path, metadata={}) as mcap:
            write(mcap)
    assert str(error.value) == f"session.mcap: {message}"
    assert not path.exists()


def test_rejected_settings(tmp_path: Path):
    with pytest.raises(
        ConfigError, match=r"^config: compression: 'gzip', expected one of \['lz4', 'zstd'\]$"
    ):
        with SessionMcapWriter.create(tmp_path / "a.mcap", metadata={}, compression="gzip"):
            pass
    with pytest.raises(
        FormatError, match=r"^a.mcap: metadata rig.serial: int, expected str keys and values$"
    ):
        with SessionMcapWriter.create(tmp_path / "a.mcap", metadata={"rig": {"serial": 3}}):
            pass
    assert not (tmp_path / "a.mcap").exists()
