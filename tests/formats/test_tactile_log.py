"""Tests of formats/tactile_log.py: round trip, the hand-packed fixture, crash leftovers and every fault."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from formats.errors import FormatError
from formats.tactile_log import TactileLogWriter, read_tactile_log

FIXTURE = Path(__file__).parent / "fixtures" / "tactile_2pads_3frames.tactile"
FIXTURE_HEADER_BYTES = 168  # preamble + padded JSON of the fixture: records start here, 44 bytes each
RECORD_BYTES = 44  # 8-byte time + 3 taxels x 3 float32


def fault(tmp_path: Path, data: bytes) -> str:
    path = tmp_path / "pads.tactile"
    path.write_bytes(data)
    with pytest.raises(FormatError) as error:
        read_tactile_log(path)
    return str(error.value)


def with_header(**changes: object) -> bytes:
    """The fixture with its JSON header fields changed, re-padded, records kept."""
    data = FIXTURE.read_bytes()
    (length,) = struct.unpack_from("<I", data, 12)
    header = json.loads(data[16 : 16 + length]) | changes
    body = json.dumps(header).encode()
    body += b" " * (-(16 + len(body)) % 8)
    return data[:8] + struct.pack("<II", 1, len(body)) + body + data[16 + length :]


def with_time(record: int, t_s: float) -> bytes:
    data = bytearray(FIXTURE.read_bytes())
    struct.pack_into("<d", data, FIXTURE_HEADER_BYTES + record * RECORD_BYTES, t_s)
    return bytes(data)


def test_round_trip_rig_layout(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pads = tuple(f"pad_{i}" for i in range(10))
    forces = rng.normal(size=(5, 660, 3)).astype(np.float32)
    times = 1000.0 + np.arange(5) / 30
    with TactileLogWriter.create(tmp_path / "pads.tactile", pads, [66] * 10) as log:
        for t, f in zip(times, forces):
            log.add_frame(t, f)
        assert not (tmp_path / "pads.tactile").exists()  # still under its temporary name
    back = read_tactile_log(tmp_path / "pads.tactile")
    assert back.pad_names == pads and back.taxels_per_pad == (66,) * 10
    assert back.t_s.tobytes() == times.tobytes()
    assert back.forces.dtype == np.float32 and back.forces.shape == (5, 660, 3)
    assert np.array_equal(back.forces, forces)
    assert not list(tmp_path.glob(".*tmp*"))


def test_reads_hand_packed_fixture() -> None:
    log = read_tactile_log(FIXTURE)
    assert log.pad_names == ("thumb_tip", "index_tip") and log.taxels_per_pad == (2, 1)
    assert log.t_s.tolist() == [100.0, 100.03125, 100.0625]
    assert log.forces.shape == (3, 3, 3)
    assert log.forces[1].tolist() == [[0.5, -0.25, 2.0], [0.0, 0.125, 2.0], [-0.5, 0.0, 0.75]]


def test_exception_while_recording_leaves_no_file(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with TactileLogWriter.create(tmp_path / "pads.tactile", ["a"], [2]) as log:
            log.add_frame(0.0, np.zeros((2, 3)))
            raise RuntimeError("driver lost")
    assert list(tmp_path.iterdir()) == []


def test_rejects_empty_file(tmp_path: Path) -> None:
    assert fault(tmp_path, b"") == "pads.tactile: file is empty, expected a .tactile header and records"


def test_rejects_truncated_final_record(tmp_path: Path) -> None:
    message = fault(tmp_path, FIXTURE.read_bytes()[:-24])
    assert (
        message
        == "pads.tactile: record 2 at byte 256: 20 of 44 bytes (truncated while recording?), expected whole records"
    )


def test_rejects_truncated_header(tmp_path: Path) -> None:
    message = fault(tmp_path, FIXTURE.read_bytes()[:100])
    assert (
        message
        == "pads.tactile: header: file ends at byte 100 inside the 152-byte JSON header, expected a complete header"
    )


def test_rejects_wrong_magic(tmp_path: Path) -> None:
    message = fault(tmp_path, b"ROSBAG V2.0\n" + FIXTURE.read_bytes()[12:])
    assert message == "pads.tactile: bytes 0-7: magic b'ROSBAG V', expected b'TDXTACT\\x00' (a .tactile log)"


def test_rejects_wrong_version(tmp_path: Path) -> None:
    data = bytearray(FIXTURE.read_bytes())
    struct.pack_into("<I", data, 8, 2)
    assert fault(tmp_path, bytes(data)) == "pads.tactile: bytes 8-11: format version 2, expected 1"


def test_rejects_unknown_units(tmp_path: Path) -> None:
    message = fault(tmp_path, with_header(units="kgf"))
    assert message == 'pads.tactile: header, "units": units "kgf" is not supported, expected one of "N"'


def test_rejects_wrong_dtype(tmp_path: Path) -> None:
    message = fault(tmp_path, with_header(force_dtype="<f8"))
    assert (
        message == 'pads.tactile: header, "force_dtype": dtype "<f8" is not supported, expected one of "<f4"'
    )


def test_rejects_missing_header_key(tmp_path: Path) -> None:
    data = FIXTURE.read_bytes().replace(b'"axes"', b'"axis"')
    assert fault(tmp_path, data) == 'pads.tactile: header: missing key "axes", expected a .tactile header'


def test_rejects_time_going_back(tmp_path: Path) -> None:
    message = fault(tmp_path, with_time(2, 99.5))
    assert (
        message == 'pads.tactile: record 2 at byte 256, "t_s": 99.5 after 100.03125, expected increasing time'
    )


def test_rejects_duplicated_time(tmp_path: Path) -> None:
    message = fault(tmp_path, with_time(1, 100.0))
    assert message == 'pads.tactile: record 1 at byte 212, "t_s": 100.0 after 100.0, expected increasing time'


def test_rejects_nan_force(tmp_path: Path) -> None:
    data = bytearray(FIXTURE.read_bytes())
    struct.pack_into("<f", data, FIXTURE_HEADER_BYTES + RECORD_BYTES + 8 + 4 * 5, float("nan"))
    assert (
        fault(tmp_path, bytes(data))
        == 'pads.tactile: record 1 at byte 212, "forces[1, Fz]": nan, expected a finite number'
    )


def test_writer_rejects_wrong_shape(tmp_path: Path) -> None:
    with pytest.raises(FormatError) as error:
        with TactileLogWriter.create(tmp_path / "pads.tactile", ["a", "b"], [3, 4]) as log:
            log.add_frame(0.0, np.zeros((7, 3)))
            log.add_frame(0.1, np.zeros((7, 2)))
    assert str(error.value) == "pads.tactile: frame 1, forces: shape (7, 2), expected (7, 3)"
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_repeated_time(tmp_path: Path) -> None:
    with pytest.raises(FormatError) as error:
        with TactileLogWriter.create(tmp_path / "pads.tactile", ["a"], [1]) as log:
            log.add_frame(0.5, np.zeros((1, 3)))
            log.add_frame(0.5, np.zeros((1, 3)))
    assert str(error.value) == "pads.tactile: frame 1, t_s: 0.5 after 0.5, expected increasing time"


def test_writer_rejects_nan(tmp_path: Path) -> None:
    with pytest.raises(FormatError) as error:
        with TactileLogWriter.create(tmp_path / "pads.tactile", ["a"], [1]) as log:
            log.add_frame(0.5, np.full((1, 3), np.nan))
    assert str(error.value) == "pads.tactile: frame 0: NaN or inf in time or forces, expected finite numbers"


def test_writer_rejects_repeated_pad_names(tmp_path: Path) -> None:
    with pytest.raises(FormatError) as error:
        TactileLogWriter.create(tmp_path / "pads.tactile", ["a", "a"], [1, 1])
    assert str(error.value) == "pads.tactile: pad_names: ['a', 'a'], expected one or more unique pad names"
