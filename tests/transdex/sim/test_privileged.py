"""Tests of transdex/sim/privileged.py: the object pose and shape the privileged-state policy reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formats.dataset_zarr import DatasetReader
from formats.errors import FormatError
from transdex import keys
from transdex.sim.glassware import max_radius, mouth_radius, rim_height, sample_glass
from transdex.sim.privileged import episode_object_poses, episode_object_shapes, object_pose, object_shape
from transdex.training.policy_dataset import dataset_stats, open_arrays


def test_the_pose_is_read_from_the_task_objects_description():
    shake = {"flask_x_m": 0.6, "flask_y_m": -0.02, "flask_yaw_rad": np.pi / 2, "seed": 3}
    np.testing.assert_allclose(object_pose(shake), [0.6, -0.02, 0.0, 1.0], atol=1e-7)
    rotate = {"glass_x_m": 0.64, "glass_y_m": 0.01, "glass_yaw_rad": 0.0, "target_x_m": 9.0}
    np.testing.assert_allclose(object_pose(rotate), [0.64, 0.01, 1.0, 0.0])
    assert object_pose({"glass_yaw_rad": 1.0, "target_diameter_m": 0.1}) is None  # pour: no position recorded
    assert object_pose({"glass_x_m": True, "glass_y_m": 0.0, "glass_yaw_rad": 0.0}) is None


def test_the_shape_is_the_named_glass_as_the_expert_builds_it():
    flask = sample_glass("conical_flask_narrow", 699, 0)
    shake = {"flask_category": "conical_flask_narrow", "flask_shape_index": 699, "flask_glass_seed": 0}
    neck = dict(flask.parameters)["neck_height_m"]
    expected = [rim_height(flask), mouth_radius(flask), max_radius(flask), neck]
    np.testing.assert_allclose(object_shape(shake), expected, rtol=1e-6)
    assert neck > 0.01
    cup = sample_glass("water_cup", 158, 0)
    rotate = {"glass_category": "water_cup", "glass_shape_index": 158}  # rotate records no glass seed: 0
    np.testing.assert_allclose(object_shape(rotate), [rim_height(cup), mouth_radius(cup), max_radius(cup), 0])
    assert object_shape({"glass_category": "teapot", "glass_shape_index": 1}) is None
    assert object_shape({"glass_category": "water_cup", "glass_shape_index": True}) is None


def test_each_episode_carries_its_sessions_pose(hold_dataset: Path):
    reader = DatasetReader.open(hold_dataset)
    poses = episode_object_poses(reader)
    assert poses.shape == (reader.episode_ends[-1], 4)
    first, second = poses[0], poses[-1]
    assert (
        np.all(poses[: reader.episode_ends[0]] == first)
        and first[0] == np.float32(0.62)
        and first[1] != second[1]
    )
    arrays = open_arrays(reader, (keys.OBJECT_POSE, keys.OBJECT_SHAPE, keys.STATE))
    assert np.array_equal(arrays[keys.OBJECT_POSE], poses)
    shapes = episode_object_shapes(reader)
    assert np.array_equal(arrays[keys.OBJECT_SHAPE], shapes) and shapes.shape == (len(poses), 4)
    stats = dataset_stats(reader, arrays)[keys.OBJECT_POSE]
    assert stats["min"][1] == pytest.approx(min(first[1], second[1])) and stats["max"][2] == 1.0


def test_a_session_without_a_pose_is_named(hold_dataset: Path, monkeypatch: pytest.MonkeyPatch):
    reader = DatasetReader.open(hold_dataset)
    bare = [
        type(info)(info.source_session, info.task, info.success, info.source_checksum, {"operator": "lab"})
        for info in reader.episodes
    ]
    monkeypatch.setattr(reader, "episodes", bare)
    with pytest.raises(FormatError, match=r"episodes\[0\]\.extra\.session_source.*no object pose"):
        episode_object_poses(reader)
