"""Tests of formats/realsense_rosbag2.py: rosbag2 folders built with bare rosbags in both storages, our
writer's round trip, and the faults, each a one-line error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from formats.camera import CameraIntrinsics
from formats.errors import FormatError
from formats.realsense_rosbag2 import (
    RealSenseRosbag2Writer,
    _cdr_image_header,
    open_realsense_rosbag2,
    ros2_layout,
)

STORE = get_typestore(Stores.ROS2_HUMBLE)
SMALL = CameraIntrinsics(width=16, height=12, fx=15.0, fy=15.5, cx=7.5, cy=5.5)
NAMESPACE = "/rig/wrist"
LAYOUT = ros2_layout(NAMESPACE)
DEPTH, COLOR = LAYOUT.depth, LAYOUT.color


def wrapper_bag(
    path: Path,
    storage: StoragePlugin,
    images: list[tuple[str, int, str]],
    topics: tuple[str, ...] = (DEPTH.topic, COLOR.topic),
    fx: float = 4.0,
) -> None:
    """A rosbag2 folder written with bare rosbags as the ROS 2 wrapper publishes: camera_info 4x3 on both
    streams, /tf_static, then ``(topic, stamp_ns, encoding)`` 4x3 images."""
    t = STORE.types

    def header(stamp_ns: int, frame: str = "camera_color_optical_frame") -> object:
        stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    with Writer(path, version=9, storage_plugin=storage) as bag:
        tf = bag.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=STORE)
        bag.write(tf, 1, STORE.serialize_cdr(t["tf2_msgs/msg/TFMessage"](transforms=[]), tf.msgtype))
        infos = {
            s.info_topic: bag.add_connection(s.info_topic, "sensor_msgs/msg/CameraInfo", typestore=STORE)
            for s in (DEPTH, COLOR)
        }
        conns = {
            topic: bag.add_connection(topic, "sensor_msgs/msg/Image", typestore=STORE) for topic in topics
        }
        roi = t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        for connection in infos.values():
            info = t["sensor_msgs/msg/CameraInfo"](
                header=header(0),
                height=3,
                width=4,
                distortion_model="plumb_bob",
                d=np.zeros(5),
                k=np.array([fx, 0, 2, 0, 4, 1.5, 0, 0, 1]),
                r=np.eye(3).ravel(),
                p=np.zeros(12),
                binning_x=0,
                binning_y=0,
                roi=roi,
            )
            bag.write(connection, 2, STORE.serialize_cdr(info, connection.msgtype))
        for i, (topic, stamp_ns, encoding) in enumerate(images):
            pixel = 2 if encoding in ("16UC1", "mono16") else 3
            pixels = np.arange(12 * pixel, dtype=np.uint8) + i
            image = t["sensor_msgs/msg/Image"](
                header=header(stamp_ns),
                height=3,
                width=4,
                encoding=encoding,
                is_bigendian=0,
                step=4 * pixel,
                data=pixels,
            )
            bag.write(conns[topic], 10**9 + i, STORE.serialize_cdr(image, "sensor_msgs/msg/Image"))


def good_images(stamps_ns: tuple[int, ...] = (10**9, 2 * 10**9)) -> list[tuple[str, int, str]]:
    return [(DEPTH.topic, s, "16UC1") for s in stamps_ns] + [(COLOR.topic, s, "rgb8") for s in stamps_ns]


def fault(path: Path) -> str:
    with pytest.raises(FormatError) as error:
        open_realsense_rosbag2(path, NAMESPACE)
    return str(error.value)


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_reads_a_folder_written_without_our_writer(tmp_path: Path, storage: StoragePlugin) -> None:
    wrapper_bag(tmp_path / "cam", storage, good_images())
    with open_realsense_rosbag2(tmp_path / "cam", NAMESPACE) as bag:
        assert bag.intrinsics == CameraIntrinsics(width=4, height=3, fx=4.0, fy=4.0, cx=2.0, cy=1.5)
        assert bag.depth_scale_m == 0.001  # the wrapper publishes no depth units
        assert bag.depth_stamps_s.tolist() == [1.0, 2.0]
        images = {(kind, i): image for kind, i, _, image in bag.iter_images()}
    expected_depth = (np.arange(24, dtype=np.uint8) + 1).view("<u2").reshape(3, 4)
    np.testing.assert_array_equal(images[("depth", 1)], expected_depth)
    np.testing.assert_array_equal(images[("color", 0)], (np.arange(36, dtype=np.uint8) + 2).reshape(3, 4, 3))


def test_cdr_header_agrees_with_rosbags() -> None:
    for frame_id in ("", "a", "camera_color_optical_frame"):
        for encoding in ("rgb8", "16UC1", "bgra8"):
            message = STORE.types["sensor_msgs/msg/Image"](
                header=STORE.types["std_msgs/msg/Header"](
                    stamp=STORE.types["builtin_interfaces/msg/Time"](sec=7, nanosec=5), frame_id=frame_id
                ),
                height=2,
                width=3,
                encoding=encoding,
                is_bigendian=0,
                step=9,
                data=np.arange(18, dtype=np.uint8),
            )
            raw = STORE.serialize_cdr(message, "sensor_msgs/msg/Image")
            header = _cdr_image_header(raw)
            assert (header.stamp_ns, header.height, header.width, header.encoding, header.step) == (
                7 * 10**9 + 5,
                2,
                3,
                encoding,
                9,
            )
            assert bytes(raw[header.data_offset : header.data_offset + header.data_length]) == bytes(
                range(18)
            )


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_round_trip(tmp_path: Path, storage: str) -> None:
    rng = np.random.default_rng(0)
    recorded = [
        (
            3.0 + i / 30,
            rng.integers(0, 4000, (12, 16), dtype=np.uint16),
            rng.integers(0, 256, (12, 16, 3), dtype=np.uint8),
        )
        for i in range(3)
    ]
    with RealSenseRosbag2Writer.create(tmp_path / "cam", SMALL, storage) as bag:
        for t, depth, color in recorded:
            bag.add_frame(t, depth, color)
    assert not [p for p in tmp_path.iterdir() if p.name != "cam"]  # renamed into place, nothing left
    assert all("tmp" not in p.name for p in (tmp_path / "cam").iterdir())
    with open_realsense_rosbag2(tmp_path / "cam") as read:
        assert read.intrinsics == read.color_intrinsics == SMALL
        np.testing.assert_allclose(read.depth_stamps_s, [r[0] for r in recorded], atol=1e-9)
        for (_, depth), (_, color), (_, d, c) in zip(
            read.iter_depth(), read.iter_color(), recorded, strict=True
        ):
            np.testing.assert_array_equal(depth, d)
            np.testing.assert_array_equal(color, c)


def test_exception_while_recording_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with RealSenseRosbag2Writer.create(tmp_path / "cam", SMALL, "sqlite3"):
            raise RuntimeError("camera unplugged")
    assert list(tmp_path.iterdir()) == []


def test_rejects_a_folder_without_metadata(tmp_path: Path) -> None:
    (tmp_path / "cam").mkdir()
    assert (
        fault(tmp_path / "cam")
        == "cam: no metadata.yaml, expected a rosbag2 folder as ros2 bag record writes it"
    )


def test_rejects_unreadable_metadata(tmp_path: Path) -> None:
    (tmp_path / "cam").mkdir()
    (tmp_path / "cam" / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    assert fault(tmp_path / "cam").startswith(
        "metadata.yaml: cannot be decoded (ReaderError: Could not load YAML"
    )


def test_rejects_missing_color_topic(tmp_path: Path) -> None:
    wrapper_bag(tmp_path / "cam", StoragePlugin.SQLITE3, good_images()[:2], topics=(DEPTH.topic,))
    assert fault(tmp_path / "cam") == (
        f'cam: topic "{COLOR.topic}": missing, expected a RealSense bag with sensor_msgs/msg/Image messages there'
    )


def test_rejects_another_namespace(tmp_path: Path) -> None:
    wrapper_bag(tmp_path / "cam", StoragePlugin.MCAP, good_images())
    with pytest.raises(FormatError, match='topic "/camera/camera/aligned_depth_to_color/image_raw": missing'):
        open_realsense_rosbag2(tmp_path / "cam")


def test_rejects_wrong_encoding(tmp_path: Path) -> None:
    images = good_images()
    images[1] = (DEPTH.topic, 2 * 10**9, "mono16")
    wrapper_bag(tmp_path / "cam", StoragePlugin.MCAP, images)
    assert fault(tmp_path / "cam") == f'cam: "{DEPTH.topic}" message 1: encoding "mono16", expected "16UC1"'


def test_rejects_stamps_going_back(tmp_path: Path) -> None:
    wrapper_bag(tmp_path / "cam", StoragePlugin.SQLITE3, good_images((2 * 10**9, 10**9)))
    assert fault(tmp_path / "cam") == (
        f'cam: "{DEPTH.topic}" message 1, "header.stamp (ns)": 1000000000 after 2000000000, expected increasing time'
    )


def test_bad_intrinsics_name_only_the_faulty_field(tmp_path: Path) -> None:
    wrapper_bag(tmp_path / "cam", StoragePlugin.SQLITE3, good_images(), fx=0.0)
    assert fault(tmp_path / "cam") == (
        f'cam: topic "{DEPTH.info_topic}": fx 0.0, expected a positive image size and focal lengths'
    )


def test_rejects_damaged_storage(tmp_path: Path) -> None:
    wrapper_bag(tmp_path / "cam", StoragePlugin.SQLITE3, good_images())
    (db,) = (tmp_path / "cam").glob("*.db3")
    db.write_bytes(b"not a database" * 100)
    assert fault(tmp_path / "cam").startswith("metadata.yaml: cannot be decoded (")


def test_rejects_a_storage_file_linked_out_of_the_folder(tmp_path: Path) -> None:
    wrapper_bag(tmp_path / "cam", StoragePlugin.SQLITE3, good_images())
    (db,) = (tmp_path / "cam").glob("*.db3")
    outside = db.rename(tmp_path / "elsewhere.db3")
    db.symlink_to(outside)
    assert fault(tmp_path / "cam") == (
        f"cam: {db.name}: resolves outside the bag folder (symlink), expected a file inside it"
    )


def test_rejects_storage_damaged_past_its_opening(tmp_path: Path) -> None:
    # Regression (fuzzing): a damaged page that opening the database does not read raised apsw's
    # CorruptError, through which rosbags reads sqlite3, as a traceback.
    wrapper_bag(tmp_path / "cam", StoragePlugin.SQLITE3, good_images())
    (db,) = (tmp_path / "cam").glob("*.db3")
    data = bytearray(db.read_bytes())
    data[5 * 4096 + 9] ^= 0x40  # the header of the messages table's page
    db.write_bytes(bytes(data))
    assert fault(tmp_path / "cam").startswith("cam: cannot be decoded (CorruptError: ")
