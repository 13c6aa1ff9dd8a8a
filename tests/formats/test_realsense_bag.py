"""Tests of formats/realsense_bag.py: round trips, a bag written without our writer, and every fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Reader, Writer
from rosbags.rosbag1 import reader as rosbag1_reader
from rosbags.typesys import Stores, get_typestore

from formats.errors import FormatError
from formats.realsense_bag import (
    COLOR_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_INFO_TOPIC,
    DEPTH_TOPIC,
    DEPTH_UNITS_TOPIC,
    CameraIntrinsics,
    RealSenseBagWriter,
    open_realsense_bag,
)

FIXTURE = Path(__file__).parent / "fixtures" / "realsense_4x3_2frames.bag"
SMALL = CameraIntrinsics(width=64, height=48, fx=60.0, fy=61.0, cx=31.5, cy=23.5)
STORE = get_typestore(Stores.ROS1_NOETIC)


def frames(n: int, seed: int = 0) -> list[tuple[float, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        (
            5.0 + i / 30,
            rng.integers(0, 4000, (48, 64), dtype=np.uint16),
            rng.integers(0, 256, (48, 64, 3), dtype=np.uint8),
        )
        for i in range(n)
    ]


def write_bag(path: Path, n: int = 6, compression: str | None = "lz4", depth_scale_m: float = 0.001) -> list:
    recorded = frames(n)
    with RealSenseBagWriter.create(path, SMALL, depth_scale_m=depth_scale_m, compression=compression) as bag:
        for t, depth, color in recorded:
            bag.add_frame(t, depth, color)
    return recorded


def raw_bag(
    path: Path,
    images: list[tuple[str, int, str, int, int]],
    topics: tuple[str, ...] = (DEPTH_TOPIC, COLOR_TOPIC),
    fx: float = 4.0,
) -> None:
    """A bag written with bare rosbags: camera_info 4x3 on both streams, then ``(topic, stamp_ns, encoding, h, w)`` images."""
    t = STORE.types
    with Writer(path) as bag:
        conns = {
            topic: bag.add_connection(topic, "sensor_msgs/msg/CameraInfo", typestore=STORE)
            for topic in (DEPTH_INFO_TOPIC, COLOR_INFO_TOPIC)
        }
        conns |= {
            topic: bag.add_connection(topic, "sensor_msgs/msg/Image", typestore=STORE) for topic in topics
        }
        roi = t["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        zero = t["std_msgs/msg/Header"](
            seq=0, stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
        )
        for topic in (DEPTH_INFO_TOPIC, COLOR_INFO_TOPIC):
            info = t["sensor_msgs/msg/CameraInfo"](
                header=zero,
                height=3,
                width=4,
                distortion_model="",
                D=np.zeros(0),
                K=np.array([fx, 0, 2, 0, 4, 1.5, 0, 0, 1]),
                R=np.eye(3).ravel(),
                P=np.zeros(12),
                binning_x=0,
                binning_y=0,
                roi=roi,
            )
            bag.write(conns[topic], 0, STORE.serialize_ros1(info, "sensor_msgs/msg/CameraInfo"))
        for seq, (topic, stamp_ns, encoding, height, width) in enumerate(images):
            pixel = 2 if encoding in ("16UC1", "mono16") else 3
            header = t["std_msgs/msg/Header"](
                seq=seq,
                stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                frame_id="",
            )
            image = t["sensor_msgs/msg/Image"](
                header=header,
                height=height,
                width=width,
                encoding=encoding,
                is_bigendian=0,
                step=width * pixel,
                data=np.zeros(height * width * pixel, np.uint8),
            )
            # Record times always increase, as a recorder's clock does; only header.stamp varies.
            bag.write(conns[topic], 10**9 + seq, STORE.serialize_ros1(image, "sensor_msgs/msg/Image"))


def good_images(stamps_ns: tuple[int, ...] = (10**9, 2 * 10**9)) -> list[tuple[str, int, str, int, int]]:
    return [(DEPTH_TOPIC, s, "16UC1", 3, 4) for s in stamps_ns] + [
        (COLOR_TOPIC, s, "rgb8", 3, 4) for s in stamps_ns
    ]


def fault(path: Path) -> str:
    with pytest.raises(FormatError) as error:
        open_realsense_bag(path)
    return str(error.value)


@pytest.mark.parametrize("compression", ["lz4", "bz2", None])
def test_round_trip(tmp_path: Path, compression: str | None) -> None:
    recorded = write_bag(tmp_path / "cam.bag", compression=compression, depth_scale_m=0.000125)
    with open_realsense_bag(tmp_path / "cam.bag") as bag:
        assert bag.intrinsics == SMALL and bag.color_intrinsics == SMALL
        assert bag.depth_scale_m == np.float32(0.000125)  # std_msgs/Float32, as librealsense stores it
        np.testing.assert_allclose(bag.depth_stamps_s, [t for t, _, _ in recorded], atol=1e-9, rtol=0)
        np.testing.assert_array_equal(bag.color_stamps_s, bag.depth_stamps_s)
        depth = list(bag.iter_depth())
        color = list(bag.iter_color())
    assert len(depth) == len(color) == len(recorded)
    for (t, d, c), (td, dd), (tc, cc) in zip(recorded, depth, color):
        assert td == tc and abs(td - t) < 1e-9
        assert dd.dtype == np.uint16 and np.array_equal(dd, d)
        assert cc.dtype == np.uint8 and cc.shape == (48, 64, 3) and np.array_equal(cc, c)


def test_iterates_only_the_chosen_indices(tmp_path: Path) -> None:
    recorded = write_bag(tmp_path / "cam.bag", n=8)
    with open_realsense_bag(tmp_path / "cam.bag") as bag:
        chosen = list(bag.iter_depth(indices=[5, 1]))
        assert [t for t, _ in chosen] == [bag.depth_stamps_s[1], bag.depth_stamps_s[5]]
        assert np.array_equal(chosen[1][1], recorded[5][1])
        assert list(bag.iter_color(indices=[])) == []
        with pytest.raises(IndexError):
            list(bag.iter_color(indices=[8]))


def test_reads_only_the_chunks_that_hold_a_chosen_image(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # 640x480 frames: one frame (depth and color) per chunk, as the recorder's bags have them.
    rng = np.random.default_rng(0)
    k = CameraIntrinsics(width=640, height=480, fx=600.0, fy=600.0, cx=319.5, cy=239.5)
    with RealSenseBagWriter.create(tmp_path / "cam.bag", k) as writer:
        for i in range(9):
            depth = rng.integers(0, 4000, (480, 640), dtype=np.uint16)
            writer.add_frame(5.0 + i / 30, depth, rng.integers(0, 256, (480, 640, 3), dtype=np.uint8))
    decompressed = []
    lz4 = rosbag1_reader.decompressors["lz4"]
    monkeypatch.setitem(rosbag1_reader.decompressors, "lz4", lambda data: decompressed.append(1) or lz4(data))
    with open_realsense_bag(tmp_path / "cam.bag") as bag:
        everything = {(kind, i): image.copy() for kind, i, _, image in bag.iter_images()}
        opened_and_full = len(decompressed)
        chosen = [(kind, i) for kind, i, _, _ in bag.iter_images([0, 3, 6], [3, 7])]
        images = {(kind, i): image.copy() for kind, i, _, image in bag.iter_images([0, 3, 6], [3, 7])}
    assert chosen == [("depth", 0), ("depth", 3), ("color", 3), ("depth", 6), ("color", 7)]
    assert all(np.array_equal(image, everything[key]) for key, image in images.items())
    # Per pass of the chosen images, the four chunks of frames 0, 3, 6 and 7 only, of 9.
    assert len(decompressed) - opened_and_full == 2 * 4


def test_reads_back_in_rosbags_with_realsense_topics(tmp_path: Path) -> None:
    recorded = write_bag(tmp_path / "cam.bag", n=2)
    with Reader(tmp_path / "cam.bag") as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics[DEPTH_TOPIC] == topics[COLOR_TOPIC] == "sensor_msgs/msg/Image"
        assert (
            topics[DEPTH_INFO_TOPIC] == "sensor_msgs/msg/CameraInfo"
            and topics[DEPTH_UNITS_TOPIC] == "std_msgs/msg/Float32"
        )
        depth_conn = [c for c in reader.connections if c.topic == DEPTH_TOPIC]
        _, _, raw = next(reader.messages(depth_conn))
        image = STORE.deserialize_ros1(raw, "sensor_msgs/msg/Image")
    assert image.encoding == "16UC1" and image.step == 128
    assert np.array_equal(image.data.view("<u2").reshape(48, 64), recorded[0][1])


def test_reads_bag_written_without_our_writer() -> None:
    with open_realsense_bag(FIXTURE) as bag:
        assert bag.intrinsics == CameraIntrinsics(width=4, height=3, fx=4.0, fy=4.5, cx=2.0, cy=1.5)
        assert bag.depth_scale_m == 0.001  # no Depth Units topic: librealsense's default
        assert bag.depth_stamps_s.tolist() == [1700000000.0, 1700000000.033333333]
        ((t, depth),) = bag.iter_depth([1])
        assert depth[2, 3] == 1101
        _, color = next(bag.iter_color())
        assert color[0, 1].tolist() == [3, 4, 5]


def test_exception_while_recording_leaves_no_file(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError):
        with RealSenseBagWriter.create(tmp_path / "cam.bag", SMALL) as bag:
            t, depth, color = frames(1)[0]
            bag.add_frame(t, depth, color)
            raise RuntimeError("camera unplugged")
    assert list(tmp_path.iterdir()) == []


def test_rejects_empty_file(tmp_path: Path) -> None:
    (tmp_path / "cam.bag").write_bytes(b"")
    assert fault(tmp_path / "cam.bag") == "cam.bag: file is empty, expected a ROS1 bag"


def test_rejects_a_file_that_is_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / "cam.bag").write_text("time_s,q.a\n")
    assert (
        fault(tmp_path / "cam.bag")
        == "cam.bag: not a readable ROS1 bag (File magic is invalid.), expected an indexed ROS1 bag v2.0"
    )


def test_rejects_truncated_bag(tmp_path: Path) -> None:
    write_bag(tmp_path / "full.bag", n=2, compression=None)
    data = (tmp_path / "full.bag").read_bytes()
    (tmp_path / "cam.bag").write_bytes(data[: len(data) // 2])
    assert fault(tmp_path / "cam.bag").startswith("cam.bag: not a readable ROS1 bag (")


def test_rejects_missing_color_topic(tmp_path: Path) -> None:
    raw_bag(tmp_path / "cam.bag", good_images()[:2], topics=(DEPTH_TOPIC,))
    assert (
        fault(tmp_path / "cam.bag")
        == f'cam.bag: topic "{COLOR_TOPIC}": missing, expected a RealSense bag with sensor_msgs/msg/Image messages there'
    )


def test_rejects_missing_depth_topic(tmp_path: Path) -> None:
    raw_bag(tmp_path / "cam.bag", good_images()[2:], topics=(COLOR_TOPIC,))
    assert (
        fault(tmp_path / "cam.bag")
        == f'cam.bag: topic "{DEPTH_TOPIC}": missing, expected a RealSense bag with sensor_msgs/msg/Image messages there'
    )


def test_rejects_wrong_encoding(tmp_path: Path) -> None:
    images = good_images()
    images[1] = (DEPTH_TOPIC, 2 * 10**9, "mono16", 3, 4)
    raw_bag(tmp_path / "cam.bag", images)
    assert (
        fault(tmp_path / "cam.bag")
        == f'cam.bag: "{DEPTH_TOPIC}" message 1: encoding "mono16", expected "16UC1"'
    )


def test_rejects_image_shape_unlike_camera_info(tmp_path: Path) -> None:
    images = good_images()
    images[2] = (COLOR_TOPIC, 10**9, "rgb8", 3, 5)
    raw_bag(tmp_path / "cam.bag", images)
    expected = f'cam.bag: "{COLOR_TOPIC}" message 0: 5x3 image, step 15, 45 bytes, big-endian 0, expected 4x3, step 12, 36 bytes, little-endian (camera_info)'
    assert fault(tmp_path / "cam.bag") == expected


def test_bad_intrinsics_name_only_the_faulty_field(tmp_path: Path) -> None:
    raw_bag(tmp_path / "cam.bag", good_images(), fx=0.0)
    expected = (
        f'cam.bag: topic "{DEPTH_INFO_TOPIC}": fx 0.0, expected a positive image size and focal lengths'
    )
    assert fault(tmp_path / "cam.bag") == expected


def test_rejects_stamps_going_back(tmp_path: Path) -> None:
    raw_bag(tmp_path / "cam.bag", good_images((2 * 10**9, 10**9)))
    assert (
        fault(tmp_path / "cam.bag")
        == f'cam.bag: "{DEPTH_TOPIC}" message 1, "header.stamp (ns)": 1000000000 after 2000000000, expected increasing time'
    )


def test_rejects_duplicated_stamps(tmp_path: Path) -> None:
    raw_bag(tmp_path / "cam.bag", good_images((10**9, 10**9)))
    assert (
        fault(tmp_path / "cam.bag")
        == f'cam.bag: "{DEPTH_TOPIC}" message 1, "header.stamp (ns)": 1000000000 after 1000000000, expected increasing time'
    )


def test_writer_rejects_wrong_image_shape(tmp_path: Path) -> None:
    t, depth, color = frames(1)[0]
    with pytest.raises(FormatError) as error:
        with RealSenseBagWriter.create(tmp_path / "cam.bag", SMALL) as bag:
            bag.add_frame(t, depth[:, :10], color)
    assert (
        str(error.value)
        == "cam.bag: frame 0, depth_mm: uint16 (48, 10), expected uint16 (48, 64) (camera_info)"
    )
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_time_going_back(tmp_path: Path) -> None:
    (t, depth, color), (_, depth2, color2) = frames(2)
    with pytest.raises(FormatError) as error:
        with RealSenseBagWriter.create(tmp_path / "cam.bag", SMALL, compression=None) as bag:
            bag.add_frame(t, depth, color)
            bag.add_frame(t - 0.5, depth2, color2)
    assert str(error.value) == "cam.bag: frame 1, t_s: 4.5 after 5.0, expected increasing time"


def test_rejects_bytes_damaged_inside_a_compressed_chunk(tmp_path: Path) -> None:
    write_bag(tmp_path / "cam.bag", n=6, compression="bz2")
    data = bytearray((tmp_path / "cam.bag").read_bytes())
    start = data.index(b"BZh")  # the first bz2 stream: a chunk of camera_info and images
    data[start + 64 : start + 96] = bytes(32)
    (tmp_path / "cam.bag").write_bytes(bytes(data))
    assert fault(tmp_path / "cam.bag") == (
        "cam.bag: cannot be decoded (OSError: Invalid data stream), "
        "expected a ROS1 bag whose chunks decompress and messages parse"
    )
