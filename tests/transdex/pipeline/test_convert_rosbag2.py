"""A session recorded with ROS 2 camera bags converts to the same dataset values as with ROS1 bags, and one
with ROS 2 robot and tactile streams to the same values as with robot.csv and tactile.tactile."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from factories import record_hold_session

from formats.dataset_zarr import DatasetReader
from formats.rig import read_rig
from formats.robot_csv import write_robot_csv
from formats.robot_stream import read_robot_stream
from formats.session import read_session, write_manifest
from formats.tactile_log import TactileLogWriter
from formats.tactile_stream import read_tactile_stream
from transdex.inspection import inspect_session
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.convert import convert_sessions


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory, small_rig: Path) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bag-formats")
    return {
        "ros1": record_hold_session(root / "ros1", small_rig),
        "ros2-sqlite3": record_hold_session(
            root / "sqlite3", small_rig, bag_format="ros2", ros2_storage="sqlite3"
        ),
        "ros2-mcap": record_hold_session(root / "mcap", small_rig, bag_format="ros2"),
    }


def test_ros2_sessions_point_cameras_at_bag_folders(sessions: dict[str, Path]) -> None:
    session = read_session(sessions["ros2-mcap"])
    wrist = session.streams["camera/wrist"]
    assert wrist.kind == "realsense_rosbag2" and wrist.path.is_dir()
    assert sorted(p.name for p in wrist.path.iterdir()) == ["metadata.yaml", "wrist.mcap"]
    assert sorted(
        p.name for p in read_session(sessions["ros2-sqlite3"]).streams["camera/wrist"].path.iterdir()
    ) == [
        "metadata.yaml",
        "wrist.db3",
    ]
    ros1 = inspect_session(sessions["ros1"]).to_dict()["streams"]
    ros2 = inspect_session(sessions["ros2-mcap"]).to_dict()["streams"]
    for found, expected in zip(ros2, ros1, strict=True):
        # The ROS1 bag holds its depth scale as a float32 (0.001 + 5e-11), the ROS 2 wrapper none (0.001).
        found_ranges, expected_ranges = found.pop("ranges"), expected.pop("ranges")
        assert found_ranges.keys() == expected_ranges.keys()
        for quantity, value in expected_ranges.items():
            np.testing.assert_allclose(found_ranges[quantity], value, rtol=1e-7)
        assert found.pop("kind") == expected.pop("kind").replace("realsense_bag", "realsense_rosbag2")
        assert found == expected


def test_convert_gives_the_same_values_from_either_bag_format(
    sessions: dict[str, Path], tmp_path: Path
) -> None:
    datasets = {}
    for name, session in sessions.items():
        summary = convert_sessions([session], tmp_path / f"{name}.zarr", None, ConvertConfig())
        assert [s.status for s in summary.sessions] == ["converted"], summary.sessions
        datasets[name] = DatasetReader.open(tmp_path / f"{name}.zarr")
    ros1 = datasets.pop("ros1")
    for reader in datasets.values():
        assert reader.num_episodes == ros1.num_episodes
        for episode in range(ros1.num_episodes):
            expected, found = ros1.get_episode(episode), reader.get_episode(episode)
            assert sorted(found) == sorted(expected)
            for key in expected:
                np.testing.assert_array_equal(found[key], expected[key], err_msg=key)
        first = json.loads(json.dumps(reader.episodes[0].extra, sort_keys=True))
        assert first == json.loads(json.dumps(ros1.episodes[0].extra, sort_keys=True))


def as_logs(session_dir: Path, out: Path) -> Path:
    """A copy of the session whose robot and tactile streams are rewritten, sample for sample, as
    robot.csv and tactile.tactile."""
    shutil.copytree(session_dir, out)
    session = read_session(out)
    rig = read_rig(session.rig_path)
    write_robot_csv(out / "robot.csv", read_robot_stream(session.streams["robot"], rig))
    tactile = read_tactile_stream(session.streams["tactile"], rig)
    with TactileLogWriter.create(out / "tactile.tactile", tactile.pad_names, tactile.taxels_per_pad) as log:
        for t_s, forces in zip(tactile.t_s, tactile.forces, strict=True):
            log.add_frame(t_s, forces)
    document = session.document
    for name, kind, path in (
        ("robot", "robot_csv", "robot.csv"),
        ("tactile", "tactile_log", "tactile.tactile"),
    ):
        shutil.rmtree(out / document["streams"][name]["path"])
        document["streams"][name] |= {"kind": kind, "path": path}
    write_manifest(out, document)
    return out


@pytest.fixture(scope="module")
def device_sessions(tmp_path_factory: pytest.TempPathFactory, small_rig: Path) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("device-formats")
    ros2 = record_hold_session(
        root / "ros2", small_rig, bag_format="ros2", ros2_storage="sqlite3", robot_tactile_format="ros2"
    )
    return {"ros2": ros2, "logs": as_logs(ros2, root / "logs")}


def convert(session: Path, out: Path) -> DatasetReader:
    summary = convert_sessions([session], out, None, ConvertConfig())
    assert [s.status for s in summary.sessions] == ["converted"], summary.sessions
    return DatasetReader.open(out)


def test_ros2_robot_and_tactile_streams_are_bag_folders(device_sessions: dict[str, Path]) -> None:
    session = read_session(device_sessions["ros2"])
    for name, kind in (("robot", "robot_rosbag2"), ("tactile", "tactile_rosbag2")):
        entry = session.streams[name]
        assert entry.kind == kind and sorted(p.name for p in entry.path.iterdir()) == [
            "metadata.yaml",
            f"{name}.db3",
        ]
    ros2 = inspect_session(device_sessions["ros2"]).to_dict()["streams"]
    logs = inspect_session(device_sessions["logs"]).to_dict()["streams"]
    log_kinds = {"robot_rosbag2": "robot_csv", "tactile_rosbag2": "tactile_log"}
    for found, expected in zip(ros2, logs, strict=True):
        kind = found.pop("kind")
        assert log_kinds.get(kind, kind) == expected.pop("kind")
        assert found == expected


def test_convert_gives_the_same_values_from_rosbag2_robot_and_tactile(
    device_sessions: dict[str, Path], sessions: dict[str, Path], tmp_path: Path
) -> None:
    ros2 = convert(device_sessions["ros2"], tmp_path / "ros2.zarr")
    logs = convert(device_sessions["logs"], tmp_path / "logs.zarr")
    # The recording with robot.csv and tactile.tactile: the same samples, its times not rounded to ns.
    recorded = convert(sessions["ros2-sqlite3"], tmp_path / "recorded.zarr")
    assert ros2.num_episodes == logs.num_episodes == recorded.num_episodes
    for episode in range(ros2.num_episodes):
        found, expected, close = (
            ros2.get_episode(episode),
            logs.get_episode(episode),
            recorded.get_episode(episode),
        )
        assert sorted(found) == sorted(expected) == sorted(close)
        for key in expected:
            np.testing.assert_array_equal(found[key], expected[key], err_msg=key)
            np.testing.assert_allclose(found[key], close[key], rtol=0, atol=1e-6, err_msg=key)
    first = json.loads(json.dumps(ros2.episodes[0].extra, sort_keys=True))
    assert first == json.loads(json.dumps(logs.episodes[0].extra, sort_keys=True))
