"""Tests of transdex/viz/episode_view.py on a tiny dataset in the converter's key layout."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from factories import rrd_verify
from viz_factories import entity_paths, read_column, write_policy_checkpoint

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError, TransDexError
from formats.rig import load_default_rig
from transdex.viz.episode_view import write_episode_view


def test_episode_is_logged_on_frame_and_session_time_and_verifies(dataset_path, tmp_path):
    out = write_episode_view(dataset_path, 1, tmp_path / "episode.rrd", meshes=False)
    result = rrd_verify(out)
    assert result.returncode == 0, result.stderr
    paths = entity_paths(out)
    rig = load_default_rig()
    assert {
        "/world/global_cloud",
        "/world/hand_object_cloud",
        "/world/tactile_points",
        "/world/robot/palm",
        "/series/joint_positions",
        "/series/state",
        "/series/arm_action",
        "/series/hand_action",
    } <= paths
    assert {f"/tactile/{pad.name}" for pad in rig.tactile.pads} <= paths
    assert not any(path.startswith("/world/policy") for path in paths)
    # Episode 1 holds dataset frames 6..10; its timestamps are 10.0 + k / 10 s.
    assert read_column(out, "world/global_cloud", "frame") == [6, 7, 8, 9, 10]
    assert np.allclose(
        read_column(out, "world/global_cloud", "session_time"), (10.0 + np.arange(5) / 10) * 1e9
    )
    reader = DatasetReader.open(dataset_path)
    mask = reader.data["tactile_points_mask"][6:11]
    assert [
        len(points) for points in read_column(out, "world/tactile_points", "Points3D:positions")
    ] == mask.sum(1).tolist()


def test_policy_chunks_are_shown_beside_the_recorded_actions(dataset_path, tmp_path):
    checkpoint = write_policy_checkpoint(tmp_path / "policy.pt", dataset_path)
    out = write_episode_view(
        dataset_path, 0, tmp_path / "episode.rrd", policy_checkpoint=checkpoint, meshes=False
    )
    assert rrd_verify(out).returncode == 0
    paths = entity_paths(out)
    assert {
        "/world/policy/arm_action",
        "/world/recorded/arm_action",
        "/series/policy/arm_action",
        "/series/policy/hand_action",
    } <= paths
    # The tiny policy predicts pred_T = 4 actions: chunks at frames 0 and 4 of the 6-frame episode.
    assert read_column(out, "world/policy/arm_action", "frame") == [0, 4]
    strips = read_column(out, "world/policy/arm_action", "LineStrips3D:strips")
    assert [len(strip[0]) for strip in strips] == [4, 4]
    assert [
        len(strip[0]) for strip in read_column(out, "world/recorded/arm_action", "LineStrips3D:strips")
    ] == [4, 2]
    assert len(read_column(out, "series/policy/arm_action", "Scalars:scalars")) == 6


def test_without_the_policy_module_the_error_is_one_line(dataset_path, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "transdex.inference", None)  # makes `import transdex.inference` fail
    with pytest.raises(TransDexError) as info:
        write_episode_view(
            dataset_path, 0, tmp_path / "episode.rrd", policy_checkpoint=tmp_path / "policy.pt"
        )
    assert str(info.value) == "policy module transdex.inference is unavailable, expected it to show a policy"
    assert not (tmp_path / "episode.rrd").exists()


def test_episode_out_of_range(dataset_path, tmp_path):
    with pytest.raises(ConfigError, match=r"^config: episode: 2, expected 0 <= episode < 2 \(pour.zarr\)$"):
        write_episode_view(dataset_path, 2, tmp_path / "episode.rrd")


def test_the_dataset_rig_is_the_rig_it_was_converted_with(dataset_path):
    rig = DatasetReader.open(dataset_path).rig()
    default = load_default_rig()
    assert rig.document == default.document and rig.joint_names == default.joint_names
