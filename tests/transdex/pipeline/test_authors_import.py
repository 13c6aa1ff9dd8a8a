"""The authors' layout -> dataset: `episode_arrays`, `convert_sessions(source=...)` and `transdex convert --from`."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import zarr
from typer.testing import CliRunner

from formats.authors_layout import FORCE_RANGES_N, read_authors_episode
from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError, FormatError
from formats.rig import load_default_rig
from transdex import keys
from transdex.geometry.transforms import quat_from_rotvec
from transdex.pipeline.authors_import import episode_arrays, pose6
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.convert import convert_sessions
from transdex.pipeline.observations import shape_meta
from transdex.robot.assembly import RobotModel
from transdex_cli.app import app

FIXTURE = Path(__file__).parents[2] / "formats" / "fixtures" / "authors_ep000"
STEP_N = (FORCE_RANGES_N[:, 1] - FORCE_RANGES_N[:, 0]) / 255.0  # one 8-bit level per channel
PRESS_N = [1.5, -2.0, 4.0]  # what make_fixture.py encodes on the thumb tip, Fz + t at frame t


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("authors") / "data.zarr"
    summary = convert_sessions([FIXTURE], path, None, ConvertConfig(), task="pour")
    assert [(s.status, s.source, s.mcap) for s in summary.sessions] == [("converted", "authors-layout", None)]
    return path


def test_the_dataset_opens_with_one_episode_of_three_frames(converted: Path):
    reader = DatasetReader.open(converted)
    assert reader.num_episodes == 1 and reader.num_frames == 3
    info = reader.episodes[0]
    assert (info.source_session, info.task, info.success) == ("fixtures/authors_ep000", "pour", True)
    assert info.extra["source"] == "authors-layout" and info.extra["source_start_s"] == pytest.approx(1.7e9)
    assert zarr.open_group(converted, mode="r")["data/point_cloud"].shape == (3, 1024, 6)
    np.testing.assert_allclose(
        reader.get_episode(0, keys=[keys.TIMESTAMP])[keys.TIMESTAMP], [0.0, 0.1, 0.2], atol=1e-6
    )


def test_red_points_become_the_tactile_points(converted: Path):
    data = DatasetReader.open(converted).get_episode(0)
    for t in range(3):
        raw = o3d.io.read_point_cloud(str(FIXTURE / "point_cloud" / f"{t:04d}.pcd"))
        red = np.all(np.asarray(raw.colors) == [1.0, 0.0, 0.0], axis=1)
        mask = data[keys.TACTILE_POINTS_MASK][t]
        assert mask.sum() == 5 and mask[:5].all(), "real rows first, then zero padding"
        np.testing.assert_allclose(data[keys.TACTILE_POINTS][t, :5], np.asarray(raw.points)[red], atol=1e-6)
        assert not data[keys.TACTILE_POINTS][t, 5:].any()
        cloud = data[keys.GLOBAL_CLOUD_ZARR][t]
        assert not np.any(np.all(cloud[:, 3:] == [1.0, 0.0, 0.0], axis=1)), (
            "no red point left in the global cloud"
        )
        assert len(np.unique(cloud[:, :3], axis=0)) == 40, "every non-red point, repeated up to 1024 by FPS"


def test_force_image_matches_the_png_within_one_half_level(converted: Path):
    data = DatasetReader.open(converted).get_episode(0)
    for t in range(3):
        expected = np.array(PRESS_N) + [0.0, 0.0, t]
        assert np.all(np.abs(data[keys.FORCE_IMAGE][t, 2:6, 1:4] - expected) <= STEP_N / 2 + 1e-5)
    np.testing.assert_array_equal(data[keys.TACTILE_FORCES][:, :3], data[keys.FORCE_IMAGE][:, 0, :3])


def test_state_and_actions_follow_the_documented_reading(converted: Path):
    data = DatasetReader.open(converted).get_episode(0)
    joints = read_authors_episode(FIXTURE).joint_positions
    np.testing.assert_allclose(data[keys.STATE][:, 6:], joints[:, 7:], atol=1e-6)
    # The fixture's orientation is the rig's ee_reference: zero rotation vector in our 6-D pose.
    np.testing.assert_allclose(data[keys.STATE][:, 3:6], 0.0, atol=1e-5)
    np.testing.assert_allclose(data[keys.HAND_ACTION], joints[[1, 2, 2], 7:], atol=1e-6)
    np.testing.assert_array_equal(
        data[keys.ACTION], np.concatenate([data[keys.ARM_ACTION], data[keys.HAND_ACTION]], 1)
    )
    assert not data[keys.GLOVE_VALID].any() and not data[keys.MOCAP_VALID].any()


def test_append_rerun_skips_the_episode(converted: Path, tmp_path: Path):
    copy = Path(shutil.copytree(converted, tmp_path / "data.zarr"))
    summary = convert_sessions([FIXTURE], copy, None, ConvertConfig(), append=True)
    assert [(s.session, s.status) for s in summary.sessions] == [("fixtures/authors_ep000", "skipped")]
    assert DatasetReader.open(copy).num_episodes == 1


def test_rotation_vector_and_quaternion_poses_agree():
    rig = load_default_rig()
    rotvec = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 0.0]])
    position = np.array([[0.5, 0.1, 0.3], [0.6, 0.0, 0.2]])
    as_rotvec = pose6(np.concatenate([position, rotvec], 1), rig)
    as_quat = pose6(np.concatenate([position, quat_from_rotvec(rotvec)], 1), rig)
    np.testing.assert_allclose(as_rotvec, as_quat, atol=1e-12)


def test_red_points_on_taxels_take_their_forces():
    rig = load_default_rig()
    episode = read_authors_episode(FIXTURE)
    taxels, _ = RobotModel.from_rig(rig).taxels(episode.joint_positions)
    pressed = [2 * 6 + 1, 100, 3]  # taxel indices; 13 lies under the fixture's thumb-tip press
    points = tuple(taxels[t, pressed].astype(np.float32) for t in range(3))
    arrays = episode_arrays(dataclasses.replace(episode, tactile_points=points), rig, ConvertConfig())
    assert {key: arrays[key].shape[1:] for key in arrays} == {
        k: s for k, (s, _) in shape_meta(rig, ConvertConfig()).items()
    }
    forces = arrays[keys.TACTILE_POINT_FORCES]
    np.testing.assert_allclose(forces[:, 0], arrays[keys.TACTILE_FORCES][:, 13], atol=1e-6)
    assert forces[0, 0, 2] > forces[0, 1, 2], "strongest normal force first"
    np.testing.assert_allclose(arrays[keys.TACTILE_POINTS][:, 0], taxels[:, 13], atol=1e-6)


def test_explicit_sources_and_a_bad_source(tmp_path: Path):
    summary = convert_sessions([FIXTURE], tmp_path / "a.zarr", None, ConvertConfig(), source="session")
    assert summary.sessions[0].status == "failed"
    assert (
        summary.sessions[0].error
        == "authors_ep000: no session.json, expected a session folder with a manifest"
    )
    summary = convert_sessions(
        [tmp_path], tmp_path / "b.zarr", None, ConvertConfig(), source="authors-layout"
    )
    assert summary.sessions[0].error.startswith(
        f"{tmp_path.name}: no meta.npz, expected an authors' episode folder"
    )
    with pytest.raises(
        ConfigError, match="config: source: 'lerobot', expected one of auto, session, authors-layout"
    ):
        convert_sessions([FIXTURE], tmp_path / "c.zarr", None, ConvertConfig(), source="lerobot")


def test_a_rig_with_another_joint_vector_is_refused():
    rig = load_default_rig()
    odd = dataclasses.replace(rig, joint_names=rig.joint_names[7:] + rig.joint_names[:7])  # hand first
    with pytest.raises(
        FormatError, match=r"^default.yaml: joints: 23 joints, hand_action_joints at q\[0, 1, "
    ):
        episode_arrays(read_authors_episode(FIXTURE), odd, ConvertConfig())


def test_cli_converts_the_fixture(tmp_path: Path):
    runner = CliRunner()
    out = tmp_path / "x.zarr"
    result = runner.invoke(app, ["convert", str(FIXTURE), "--zarr", str(out), "--json", "--task", "shake"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert (summary["converted"], summary["frames"], summary["sessions"][0]["source"]) == (
        1,
        3,
        "authors-layout",
    )
    assert DatasetReader.open(out).episodes[0].task == "shake"
    again = runner.invoke(
        app, ["convert", str(FIXTURE), "--zarr", str(out), "--from", "authors-layout", "--append", "--json"]
    )
    assert again.exit_code == 0 and json.loads(again.stdout)["skipped"] == 1
