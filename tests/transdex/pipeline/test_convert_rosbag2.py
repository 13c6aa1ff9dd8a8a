"""A session recorded with ROS 2 camera bags converts to the same dataset values as with ROS1 bags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from factories import record_hold_session

from formats.dataset_zarr import DatasetReader
from formats.session import read_session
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
