"""Tests of formats/tactile_rosbag2.py: folders built with bare rosbags in both storages, our writer's round
trip, and the faults, each a one-line error."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from formats.errors import FormatError
from formats.tactile_rosbag2 import DEFAULT_TOPIC, TactileRosbag2Writer, read_tactile_rosbag2

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
PADS, COUNTS = ("thumb", "index"), (2, 3)
TYPE = "std_msgs/msg/Float32MultiArray"


def frame(
    values: np.ndarray, sizes: tuple[int, int] = (5, 3), strides: tuple[int, int] = (15, 3), offset: int = 0
) -> object:
    dims = [
        T["std_msgs/msg/MultiArrayDimension"](label=label, size=size, stride=stride)
        for label, size, stride in zip(("taxel", "axis"), sizes, strides, strict=True)
    ]
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=offset)
    return T[TYPE](layout=layout, data=np.asarray(values, dtype=np.float32).ravel())


def forces(k: int) -> np.ndarray:
    return (np.arange(15, dtype=np.float32) + k).reshape(5, 3)


def tactile_bag(
    path: Path, storage: StoragePlugin, frames: list[tuple[int, object]], msgtype: str = TYPE
) -> Path:
    """A rosbag2 folder written with bare rosbags: ``(receive time ns, message)`` on the default topic."""
    with Writer(path, version=9, storage_plugin=storage) as bag:
        connection = bag.add_connection(DEFAULT_TOPIC, msgtype, typestore=STORE)
        for received_ns, message in frames:
            bag.write(connection, received_ns, STORE.serialize_cdr(message, msgtype))
    return path


def good_frames() -> list[tuple[int, object]]:
    return [(10**9 + k * 10**7, frame(forces(k))) for k in range(3)]


def fault(path: Path) -> str:
    with pytest.raises(FormatError) as error:
        read_tactile_rosbag2(path, PADS, COUNTS)
    return str(error.value)


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_reads_a_folder_written_without_our_writer(tmp_path: Path, storage: StoragePlugin) -> None:
    log = read_tactile_rosbag2(tactile_bag(tmp_path / "tactile", storage, good_frames()), PADS, COUNTS)
    np.testing.assert_array_equal(log.t_s, [1.0, 1.01, 1.02])  # receive times
    assert log.forces.dtype == np.float32 and not log.forces.flags.writeable
    np.testing.assert_array_equal(log.forces, np.stack([forces(k) for k in range(3)]))
    assert log.pad_names == PADS and log.taxels_per_pad == COUNTS  # from the rig


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_round_trip(tmp_path: Path, storage: str) -> None:
    rng = np.random.default_rng(0)
    written = [(2.0 + k / 30, rng.normal(size=(5, 3)).astype(np.float32)) for k in range(4)]
    with TactileRosbag2Writer.create(tmp_path / "tactile", PADS, COUNTS, storage) as writer:
        for t_s, values in written:
            writer.add_frame(t_s, values)
    assert [p.name for p in tmp_path.iterdir()] == ["tactile"]
    log = read_tactile_rosbag2(tmp_path / "tactile", PADS, COUNTS)
    np.testing.assert_allclose(log.t_s, [t for t, _ in written], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(log.forces, np.stack([f for _, f in written]))


def test_writer_checks_frames_and_leaves_nothing_on_error(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=r"tactile: frame 1, forces: shape \(4, 3\), expected \(5, 3\)"):
        with TactileRosbag2Writer.create(tmp_path / "tactile", PADS, COUNTS) as writer:
            writer.add_frame(0.0, forces(0))
            writer.add_frame(0.1, np.zeros((4, 3)))
    with pytest.raises(FormatError, match="frame 1, t_s: 1e-10 in the ns of the frame before"):
        with TactileRosbag2Writer.create(tmp_path / "tactile", PADS, COUNTS) as writer:
            writer.add_frame(0.0, forces(0))
            writer.add_frame(1e-10, forces(1))
    assert list(tmp_path.iterdir()) == []


FAULTS = {
    "wrong taxel count": (
        [(10**9, frame(np.zeros((4, 3)), (4, 3), (12, 3)))],
        TYPE,
        f'tactile: "{DEFAULT_TOPIC}" message 0, layout.dim: sizes [4, 3], expected [5, 3]: '
        "the rig's 5 taxels, then Fx, Fy, Fz",
    ),
    "transposed strides": (
        [(10**9, frame(forces(0), (5, 3), (3, 1)))],
        TYPE,
        f'tactile: "{DEFAULT_TOPIC}" message 0, layout: strides [3, 1], data_offset 0, 15 values, '
        "expected strides [15, 3], data_offset 0, 15 values (row-major)",
    ),
    "data cut short": (
        [(10**9, T[TYPE](layout=frame(forces(0)).layout, data=np.zeros(14, np.float32)))],
        TYPE,
        f'tactile: "{DEFAULT_TOPIC}" message 0, layout: strides [15, 3], data_offset 0, 14 values, '
        "expected strides [15, 3], data_offset 0, 15 values (row-major)",
    ),
    "NaN": (
        good_frames()[:1] + [(2 * 10**9, frame(np.where(np.arange(15).reshape(5, 3) == 7, np.nan, 0.0)))],
        TYPE,
        f'tactile: "{DEFAULT_TOPIC}" message 1, "forces[2, Fy]": nan, expected a finite number',
    ),
    "receive times repeat": (
        [(10**9, frame(forces(0))), (10**9, frame(forces(1)))],
        TYPE,
        f'tactile: "{DEFAULT_TOPIC}" message 1, "receive time (ns)": 1000000000 after 1000000000, '
        "expected increasing time",
    ),
    "wrong type": (
        [(10**9, T["std_msgs/msg/Float64MultiArray"](layout=frame(forces(0)).layout, data=np.zeros(15)))],
        "std_msgs/msg/Float64MultiArray",
        f'tactile: topic "{DEFAULT_TOPIC}": message type std_msgs/msg/Float64MultiArray, expected {TYPE}',
    ),
    "empty topic": (
        [],
        TYPE,
        f'tactile: topic "{DEFAULT_TOPIC}": no messages, expected a tactile rosbag2 with {TYPE} messages there',
    ),
}


@pytest.mark.parametrize("name", FAULTS)
def test_faults_are_one_line(tmp_path: Path, name: str) -> None:
    frames, msgtype, expected = FAULTS[name]
    assert fault(tactile_bag(tmp_path / "tactile", StoragePlugin.MCAP, frames, msgtype)) == expected


def test_rejects_another_topic(tmp_path: Path) -> None:
    bag = tactile_bag(tmp_path / "tactile", StoragePlugin.SQLITE3, good_frames())
    with pytest.raises(
        FormatError, match='tactile: topic "/paxini/forces": missing, expected a tactile rosbag2'
    ):
        read_tactile_rosbag2(bag, PADS, COUNTS, "/paxini/forces")


@pytest.mark.parametrize(("length", "error"), [(2**62, "MemoryError"), (2**64 - 1, "OverflowError")])
def test_rejects_an_mcap_record_length_past_memory(tmp_path: Path, length: int, error: str) -> None:
    # Regression (fuzzing): rosbags reads an MCAP record in one read of its length, and a damaged length
    # raised MemoryError or OverflowError as a traceback.
    bag = tactile_bag(tmp_path / "tactile", StoragePlugin.MCAP, good_frames())
    (mcap,) = bag.glob("*.mcap")
    data = bytearray(mcap.read_bytes())
    summary_start = struct.unpack_from("<Q", data, len(data) - 28)[0]  # the footer's, before the magic
    struct.pack_into("<Q", data, summary_start + 1, length)  # its first record's length
    mcap.write_bytes(bytes(data))
    assert fault(bag).startswith(f"metadata.yaml: cannot be decoded ({error}")


def test_rejects_metadata_whose_topic_differs_from_the_storage(tmp_path: Path) -> None:
    # Regression (fuzzing): rosbags gives no messages of a topic whose metadata.yaml entry (here its type
    # hash) differs from the storage's; the reader then failed on no frames with a traceback.
    bag = tactile_bag(tmp_path / "tactile", StoragePlugin.SQLITE3, good_frames())
    metadata = bag / "metadata.yaml"
    metadata.write_text(metadata.read_text().replace("RIHS01_0", "RIHS01_1"))
    assert fault(bag) == (
        f'metadata.yaml: topic "{DEFAULT_TOPIC}": 3 messages, none of them in the storage files, '
        "expected the name, type, serialization format, QoS profiles and type hash the storage gives it"
    )
