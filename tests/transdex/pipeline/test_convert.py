"""`convert`: sessions -> dataset + MCAP, read back by zarr, a DP3-style loader and rerun's checker."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr
from factories import record_hold_session

from formats.dataset_zarr import DatasetReader
from formats.errors import FormatError
from formats.mcap_session import summarize_mcap
from formats.tactile_log import TactileLogWriter, read_tactile_log
from transdex import keys
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.convert import _Workers, convert_sessions

RERUN = Path(sys.executable).with_name("rerun")


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory, hold_session: Path) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("converted")
    summary = convert_sessions([hold_session], out / "data.zarr", out / "mcap", ConvertConfig())
    assert [s.status for s in summary.sessions] == ["converted"]
    return out / "data.zarr", out / "mcap"


def test_dp3_style_loader_reads_the_dataset(converted: tuple[Path, Path]):
    root = zarr.open_group(converted[0], mode="r")
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and ends[-1] == root["data/point_cloud"].shape[0]
    for key in ("point_cloud", "state", "action"):
        assert root[f"data/{key}"].shape[0] == ends[-1]
    episode = {key: root[f"data/{key}"][0 : ends[0]] for key in ("point_cloud", "state", "action")}
    assert episode["point_cloud"].shape[1:] == (1024, 6) and episode["state"].shape[1:] == (22,)
    assert episode["action"].shape[1:] == (22,)
    assert (converted[0] / ".zgroup").exists(), "zarr v2 on-disk format by default"


def test_frames_hold_the_papers_observations(converted: tuple[Path, Path]):
    reader = DatasetReader.open(converted[0])
    data = reader.get_episode(0)
    cloud = data[keys.GLOBAL_CLOUD_ZARR]
    assert np.all(cloud[..., 2] >= ConvertConfig().workspace_lo[2] - 1e-6), (
        "the workspace crop removes the table top"
    )
    assert np.all((cloud[..., 3:] >= 0) & (cloud[..., 3:] <= 1))
    assert data[keys.HAND_OBJECT_CLOUD].shape[1:] == (1024, 3)
    assert data[keys.FORCE_IMAGE].shape[1:] == (22, 30, 3)
    np.testing.assert_allclose(data[keys.ACTION][:, :6], data[keys.ARM_ACTION])
    # The hold controller keeps the EE at its target: state's pose matches the arm action.
    np.testing.assert_allclose(data[keys.STATE][:, :3], data[keys.ARM_ACTION][:, :3], atol=0.01)
    assert reader.episodes[0].task == "pour" and reader.episodes[0].source_checksum.startswith("sha256:")
    assert set(reader.stats[keys.STATE]) >= {"min", "max", "mean", "std", "q01", "q99"}


def test_mcap_passes_rerun_check(converted: tuple[Path, Path]):
    mcap = converted[1] / "hold-seed0.mcap"
    summary = summarize_mcap(mcap)
    assert {"/global_cloud", "/hand_object_cloud", "/tactile_points", "/tf", "/camera/wrist/depth"} <= set(
        summary.channels
    )
    assert {"rig", "manifest"} <= set(summary.metadata)
    check = subprocess.run(
        [str(RERUN), "mcap", "check", str(mcap)], capture_output=True, text=True, timeout=120
    )
    assert check.returncode == 0, check.stdout + check.stderr


def test_same_inputs_same_bytes_whatever_the_workers(
    tmp_path: Path, hold_session: Path, converted: tuple[Path, Path]
):
    convert_sessions([hold_session], tmp_path / "data.zarr", tmp_path / "mcap", ConvertConfig(), workers=2)
    assert _digest(tmp_path / "data.zarr") == _digest(converted[0])
    assert _digest(tmp_path / "mcap") == _digest(converted[1])


def test_append_converts_only_what_is_missing(tmp_path: Path, small_rig: Path, hold_session: Path):
    dataset = tmp_path / "data.zarr"
    convert_sessions([hold_session], dataset, None, ConvertConfig())
    second = record_hold_session(tmp_path / "hold-seed1", small_rig, seed=1)
    summary = convert_sessions([hold_session, second], dataset, None, ConvertConfig(), append=True)
    assert {s.session: s.status for s in summary.sessions} == {
        "hold-seed0": "skipped",
        "hold-seed1": "converted",
    }
    reader = DatasetReader.open(dataset)
    assert [e.source_session for e in reader.episodes] == ["hold-seed0", "hold-seed1"]


def test_existing_dataset_needs_append(tmp_path: Path, hold_session: Path):
    convert_sessions([hold_session], tmp_path / "data.zarr", None, ConvertConfig())
    with pytest.raises(FormatError, match="already exists, expected a new path, or --append"):
        convert_sessions([hold_session], tmp_path / "data.zarr", None, ConvertConfig())


def test_bad_session_is_reported_and_the_others_convert(tmp_path: Path, hold_session: Path):
    bad = tmp_path / "bad"
    shutil.copytree(hold_session, bad)
    (bad / "robot.csv").write_text("time_s\n")
    dataset = tmp_path / "data.zarr"
    convert_sessions([hold_session], dataset, None, ConvertConfig())
    before = _digest(dataset)
    summary = convert_sessions([bad, hold_session], dataset, None, ConvertConfig(), append=True)
    status = {s.session: (s.status, s.error) for s in summary.sessions}
    assert status["hold-seed0"] == ("skipped", None)
    assert status["bad"][0] == "failed" and status["bad"][1].startswith("robot.csv: ")
    assert _digest(dataset) == before, "a failed session leaves the dataset exactly as it was"


def test_gap_splits_the_episode_and_is_reported(tmp_path: Path, hold_session: Path):
    gapped = tmp_path / "gapped"
    shutil.copytree(hold_session, gapped)
    log = read_tactile_log(gapped / "tactile.tactile")
    keep = (log.t_s < log.t_s[0] + 0.35) | (log.t_s > log.t_s[0] + 0.65)
    with TactileLogWriter.create(gapped / "tactile.tactile", log.pad_names, log.taxels_per_pad) as writer:
        for t, forces in zip(log.t_s[keep], log.forces[keep]):
            writer.add_frame(float(t), np.array(forces))
    summary = convert_sessions([gapped], tmp_path / "data.zarr", None, ConvertConfig())
    result = summary.sessions[0]
    assert result.status == "converted" and result.episodes == 2 and result.dropped_frames >= 2
    assert any(g["stream"] == "tactile" for g in result.gaps)
    reader = DatasetReader.open(tmp_path / "data.zarr")
    assert json.loads(json.dumps(reader.episodes[1].extra))["segment"] == 1


def test_a_damaged_second_camera_is_named(tmp_path: Path, hold_session: Path):
    """The cameras' bags are opened on threads of their own; a damaged one still fails its session with its
    own file named, whichever camera it is."""
    damaged = tmp_path / "damaged"
    shutil.copytree(hold_session, damaged)
    bags = sorted((damaged / "cameras").glob("*.bag"))
    assert len(bags) == 2
    data = bytearray(bags[1].read_bytes())
    data[len(data) // 2 : len(data) // 2 + 4096] = bytes(4096)  # inside a compressed chunk: found by the scan
    bags[1].write_bytes(bytes(data))
    summary = convert_sessions([damaged], tmp_path / "data.zarr", None, ConvertConfig(), workers=2)
    (result,) = summary.sessions
    assert result.status == "failed" and result.error.startswith(f"{bags[1].name}: "), result.error
    assert not (tmp_path / "data.zarr").exists()


def test_blocks_are_the_parents_until_the_workers_are_up():
    workers = _Workers(2)
    try:
        first = workers.submit(os.getpid).result()  # the fork server takes seconds to import the converter
        assert workers.ready.wait(300)
        later = {workers.submit(os.getpid).result() for _ in range(4)}
    finally:
        workers.shutdown()
    assert first == os.getpid() and os.getpid() not in later and len(later) <= 2
