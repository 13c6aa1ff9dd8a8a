"""Tests of formats/dataset_zarr.py: round trip, zarr's own reader, append copy-on-write, faults, determinism."""

import hashlib
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import zarr

from formats import dataset_zarr
from formats.dataset_zarr import ATTRIBUTE, EPISODE_ENDS, DatasetReader, DatasetWriter, EpisodeInfo, Feature
from formats.errors import FormatError
from formats.stats import RunningStats
from transdex.keys import ACTION, FORCE_IMAGE, GLOBAL_CLOUD_ZARR, STATE

SHAPE_META = {
    GLOBAL_CLOUD_ZARR: ((16, 6), "float32"),
    FORCE_IMAGE: ((2, 3, 3), "float32"),
    STATE: ((22,), "float32"),
    ACTION: ((22,), "float32"),
}
RIG = {"name": "test_rig", "cameras": {"wrist": {"width": 640}}}
CHUNK_FRAMES = 4


def _episode(seed: int, num_frames: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        key: rng.normal(size=(num_frames, *shape)).astype(dtype) for key, (shape, dtype) in SHAPE_META.items()
    }


def _info(index: int) -> EpisodeInfo:
    return EpisodeInfo(
        f"session_{index:02d}", "pour", index % 2 == 0, f"sha256:{index:064x}", {"operator": "a"}
    )


def _write(path: Path, episodes: list[dict[str, np.ndarray]], zarr_format: int = 2) -> Path:
    with DatasetWriter.create(
        path, SHAPE_META, RIG, zarr_format=zarr_format, chunk_frames=CHUNK_FRAMES
    ) as writer:
        for index, episode in enumerate(episodes):
            writer.add_episode(episode, _info(index))
    return path


def _files(root: Path) -> dict[str, tuple[int, str]]:
    """Every file under ``root``: relative path -> (inode, sha256 of the bytes)."""
    return {
        str(p.relative_to(root)): (p.stat().st_ino, hashlib.sha256(p.read_bytes()).hexdigest())
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _siblings(path: Path) -> list[str]:
    return sorted(p.name for p in path.parent.iterdir() if p.name != path.name)


@pytest.fixture
def two_episodes() -> list[dict[str, np.ndarray]]:
    return [_episode(0, 7), _episode(1, 5)]


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_round_trip_reads_back_in_zarr(tmp_path, two_episodes, zarr_format):
    path = _write(tmp_path / "demo.zarr", two_episodes, zarr_format)
    root = zarr.open_group(path, mode="r")
    np.testing.assert_array_equal(root["meta"][EPISODE_ENDS][:], np.array([7, 12], dtype=np.int64))
    assert root["meta"][EPISODE_ENDS].dtype == np.int64
    for key in SHAPE_META:
        np.testing.assert_array_equal(root["data"][key][:], np.concatenate([e[key] for e in two_episodes]))
        assert root["data"][key].chunks[0] == CHUNK_FRAMES
    v2_files = [(path / ".zgroup").is_file(), (path / "data" / STATE / ".zarray").is_file()]
    assert v2_files == ([True, True] if zarr_format == 2 else [False, False])
    assert (path / "zarr.json").is_file() == (zarr_format == 3)
    assert _siblings(path) == []


def test_reader_exposes_metadata_and_episodes(tmp_path, two_episodes):
    reader = DatasetReader.open(_write(tmp_path / "demo.zarr", two_episodes))
    assert (reader.num_episodes, reader.num_frames, reader.zarr_format) == (2, 12, 2)
    assert reader.episode_slice(1) == slice(7, 12)
    assert reader.episodes == [_info(0), _info(1)]
    assert reader.rig_document == RIG
    assert reader.shape_meta[STATE] == Feature((22,), "float32")
    assert reader.source_sessions() == {
        "session_00": _info(0).source_checksum,
        "session_01": _info(1).source_checksum,
    }
    np.testing.assert_array_equal(reader.get_episode(1, keys=[STATE])[STATE], two_episodes[1][STATE])
    assert list(reader.get_episode(0)) == sorted(SHAPE_META)
    cloud = np.concatenate([e[GLOBAL_CLOUD_ZARR] for e in two_episodes]).reshape(-1, 6).astype(np.float64)
    np.testing.assert_array_equal(reader.stats[GLOBAL_CLOUD_ZARR]["max"], cloud.max(axis=0))
    np.testing.assert_allclose(reader.stats[GLOBAL_CLOUD_ZARR]["std"], cloud.std(axis=0), rtol=1e-12)
    np.testing.assert_array_equal(reader.stats[GLOBAL_CLOUD_ZARR]["q99"], np.quantile(cloud, 0.99, axis=0))
    assert reader.created_by.startswith("transdex ")


def test_dp3_style_loader_reads_episodes(tmp_path, two_episodes):
    # What DP3 / diffusion_policy do: open with zarr, read episode_ends, slice the concatenated arrays.
    root = zarr.open_group(_write(tmp_path / "demo.zarr", two_episodes), mode="r")
    ends = root["meta"]["episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    data = {key: root["data"][key][:] for key in ("point_cloud", "state", "action")}
    for index, (start, end) in enumerate(zip(starts, ends)):
        for key, array in data.items():
            np.testing.assert_array_equal(array[start:end], two_episodes[index][key])


def test_add_frame_round_trips_and_leaves_the_callers_frame_alone(tmp_path, two_episodes):
    path = tmp_path / "frames.zarr"
    with DatasetWriter.create(path, SHAPE_META, RIG, chunk_frames=CHUNK_FRAMES) as writer:
        for t in range(7):
            frame = {key: two_episodes[0][key][t].copy() for key in SHAPE_META}
            keys_before = list(frame)
            writer.add_frame(frame)
            assert list(frame) == keys_before
            frame[STATE][:] = -1.0  # the writer must have copied the array
        writer.save_episode(_info(0))
    reader = DatasetReader.open(path)
    for key in SHAPE_META:
        np.testing.assert_array_equal(reader.get_episode(0)[key], two_episodes[0][key])


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_append_adds_episodes_keeps_old_data_and_links_sealed_chunks(tmp_path, two_episodes, zarr_format):
    path = _write(tmp_path / "demo.zarr", two_episodes, zarr_format)
    before = _files(path)
    with DatasetWriter.append_to(path) as writer:
        writer.add_episode(_episode(2, 6), _info(2))
    reader = DatasetReader.open(path)
    assert reader.num_episodes == 3 and list(reader.episode_ends) == [7, 12, 18]
    assert reader.episodes[2] == _info(2)
    for index, episode in enumerate([*two_episodes, _episode(2, 6)]):
        for key in SHAPE_META:
            np.testing.assert_array_equal(reader.get_episode(index)[key], episode[key])
    # 12 old frames, 4 per chunk: chunks 0..2 are complete and shared (same inode), not copied.
    first_chunk = "0.0" if zarr_format == 2 else "c/0/0"
    sealed = str(Path("data") / STATE / first_chunk)
    assert _files(path)[sealed][0] == before[sealed][0]
    assert _siblings(path) == []
    # Appending gives the very bytes of writing all three episodes at once.
    direct = _write(tmp_path / "direct" / "demo.zarr", [*two_episodes, _episode(2, 6)], zarr_format)
    assert {name: digest for name, (_, digest) in _files(path).items()} == {
        name: digest for name, (_, digest) in _files(direct).items()
    }


def test_failed_append_leaves_the_original_identical(tmp_path, two_episodes):
    path = _write(tmp_path / "demo.zarr", two_episodes)
    before = _files(path)
    with pytest.raises(RuntimeError, match="conversion failed"):
        with DatasetWriter.append_to(path) as writer:
            writer.add_episode(_episode(2, 6), _info(2))
            raise RuntimeError("conversion failed")
    assert _files(path) == before
    assert _siblings(path) == []
    assert DatasetReader.open(path).num_episodes == 2


def test_killed_append_leaves_the_original_and_the_next_append_cleans_up(tmp_path, two_episodes):
    path = _write(tmp_path / "demo.zarr", two_episodes)
    before = _files(path)
    script = textwrap.dedent(f"""
        import os, signal, numpy as np
        from formats.dataset_zarr import DatasetWriter, EpisodeInfo
        writer = DatasetWriter.append_to({str(path)!r})
        writer.add_episode({{key: np.zeros((9, *shape), dtype) for key, (shape, dtype) in {SHAPE_META!r}.items()}},
                           EpisodeInfo("killed", "pour", True, "x"))
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    process = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == -signal.SIGKILL, stderr
    assert _siblings(path) == [f".demo.zarr.tmp-{process.pid}"]
    assert _files(path) == before
    with DatasetWriter.append_to(path) as writer:
        writer.add_episode(_episode(2, 6), _info(2))
    assert _siblings(path) == []
    assert DatasetReader.open(path).source_sessions().keys() == {"session_00", "session_01", "session_02"}


def test_append_refuses_while_another_live_writer_stages(tmp_path, two_episodes):
    path = _write(tmp_path / "demo.zarr", two_episodes)
    live = tmp_path / f".demo.zarr.tmp-{os.getppid()}"  # the parent process is alive
    live.mkdir()
    with pytest.raises(FormatError) as error:
        DatasetWriter.append_to(path)
    assert (
        str(error.value)
        == f"demo.zarr: {live.name} belongs to running process {os.getppid()}, expected one writer at a time"
    )
    assert live.is_dir()


def test_an_interrupted_swap_is_reported_not_guessed(tmp_path, two_episodes):
    path = _write(tmp_path / "demo.zarr", two_episodes)
    dead_pid = 2**30  # above any pid_max: no such process
    path.rename(tmp_path / f".demo.zarr.old-{dead_pid}")
    with pytest.raises(FormatError) as error:
        DatasetWriter.append_to(path)
    assert str(error.value) == (
        f"demo.zarr: missing, but .demo.zarr.old-{dead_pid} holds it from before an "
        f"interrupted append, expected renaming .demo.zarr.old-{dead_pid} back to demo.zarr"
    )


def test_units_and_frames_round_trip(tmp_path):
    shape_meta = {STATE: Feature((22,), "float32", units="rad", frame="base")}
    with DatasetWriter.create(tmp_path / "demo.zarr", shape_meta, RIG) as writer:
        writer.add_episode({STATE: np.zeros((3, 22), np.float32)}, _info(0))
    reader = DatasetReader.open(tmp_path / "demo.zarr")
    assert reader.shape_meta == shape_meta
    assert reader.stats[STATE]["std"].tolist() == [0.0] * 22


def test_failed_create_leaves_nothing(tmp_path, two_episodes):
    path = tmp_path / "demo.zarr"
    with pytest.raises(RuntimeError):
        with DatasetWriter.create(path, SHAPE_META, RIG) as writer:
            writer.add_episode(two_episodes[0], _info(0))
            raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_same_inputs_give_the_same_bytes(tmp_path, two_episodes, zarr_format):
    first = _write(tmp_path / "a" / "demo.zarr", two_episodes, zarr_format)
    second = _write(tmp_path / "b" / "demo.zarr", two_episodes, zarr_format)
    hashes = {name: digest for name, (_, digest) in _files(first).items()}
    assert hashes == {name: digest for name, (_, digest) in _files(second).items()}
    assert len(hashes) > 10


# --- One test per rejected fault, with the exact message ------------------------------------------


def _frame(**changes: np.ndarray) -> dict[str, np.ndarray]:
    frame = {key: np.zeros(shape, dtype) for key, (shape, dtype) in SHAPE_META.items()}
    frame.update(changes)
    return frame


@pytest.mark.parametrize(
    ("frame", "message"),
    [
        (
            {k: v for k, v in _frame().items() if k != STATE},
            "episode 0, frame 1: missing key 'state', expected the keys action, force_image, point_cloud, state",
        ),
        (
            _frame(img=np.zeros(3)),
            "episode 0, frame 1: unknown key 'img', expected only the keys action, force_image, point_cloud, state",
        ),
        (_frame(state=np.zeros(21, np.float32)), "episode 0, frame 1, 'state': shape (21,), expected (22,)"),
        (
            _frame(state=np.zeros(22, np.float64)),
            "episode 0, frame 1, 'state': dtype float64, expected float32",
        ),
        (
            _frame(point_cloud=np.where(np.eye(16, 6, k=2, dtype=bool), np.nan, 0).astype(np.float32)),
            "episode 0, frame 1, 'point_cloud': non-finite value nan at index (0, 2), expected finite values",
        ),
    ],
)
def test_add_frame_rejects(tmp_path, frame, message):
    writer = DatasetWriter.create(tmp_path / "demo.zarr", SHAPE_META, RIG)
    writer.add_frame(_frame())
    with pytest.raises(FormatError) as error:
        writer.add_frame(frame)
    assert str(error.value) == f"demo.zarr: {message}"
    writer.abort()
    assert list(tmp_path.iterdir()) == []


def test_add_episode_rejects_unequal_lengths(tmp_path, two_episodes):
    episode = dict(two_episodes[0], state=two_episodes[0][STATE][:6])
    with DatasetWriter.create(tmp_path / "demo.zarr", SHAPE_META, RIG) as writer:
        with pytest.raises(FormatError) as error:
            writer.add_episode(episode, _info(0))
        writer.add_episode(two_episodes[0], _info(0))
    assert str(error.value) == "demo.zarr: episode 0, 'state': shape (6, 22), expected (7, 22)"


def test_finalize_rejects_unsaved_frames(tmp_path):
    writer = DatasetWriter.create(tmp_path / "demo.zarr", SHAPE_META, RIG)
    writer.add_frame(_frame())
    with pytest.raises(FormatError) as error:
        writer.finalize()
    assert (
        str(error.value)
        == "demo.zarr: episode 0: 1 frames added but not saved, expected save_episode() before finalize()"
    )
    writer.abort()


def test_create_rejects_an_existing_path(tmp_path, two_episodes):
    path = _write(tmp_path / "demo.zarr", two_episodes)
    with pytest.raises(FormatError) as error:
        DatasetWriter.create(path, SHAPE_META, RIG)
    assert (
        str(error.value)
        == "demo.zarr: already exists, expected a new path (DatasetWriter.append_to adds episodes)"
    )


def _tamper_lengths(root: zarr.Group) -> None:
    root["data"][STATE].resize((11, 22))


def _tamper_ends_order(root: zarr.Group) -> None:
    root["meta"][EPISODE_ENDS][:] = np.array([7, 3], dtype=np.int64)


def _tamper_ends_total(root: zarr.Group) -> None:
    root["meta"][EPISODE_ENDS][:] = np.array([7, 10], dtype=np.int64)


def _tamper_version(root: zarr.Group) -> None:
    root.attrs[ATTRIBUTE] = dict(root.attrs[ATTRIBUTE], format_version=2)


def _tamper_undeclared_array(root: zarr.Group) -> None:
    root["data"].create_array("img", shape=(12, 2), dtype="uint8")


@pytest.mark.parametrize(
    ("tamper", "message"),
    [
        (_tamper_lengths, "data/state: length 11, expected 12 (the length of data/action)"),
        (_tamper_ends_order, "meta/episode_ends: 3 at episode 1 after 7, expected strictly increasing ends"),
        (_tamper_ends_total, "meta/episode_ends: last end 10, expected 12 (the length of every data array)"),
        (_tamper_version, "transdex_dataset.format_version: unsupported version 2, expected 1"),
        (
            _tamper_undeclared_array,
            "data/img: not declared in shape_meta, expected only action, force_image, point_cloud, state",
        ),
    ],
)
def test_reader_rejects(tmp_path, two_episodes, tamper, message):
    path = _write(tmp_path / "demo.zarr", two_episodes)
    tamper(zarr.open_group(path, mode="r+"))
    with pytest.raises(FormatError) as error:
        DatasetReader.open(path)
    assert str(error.value) == f"demo.zarr: {message}"


def test_reader_rejects_a_folder_that_is_not_a_dataset(tmp_path):
    zarr.open_group(tmp_path / "plain.zarr", mode="w", zarr_format=2)
    with pytest.raises(FormatError) as error:
        DatasetReader.open(tmp_path / "plain.zarr")
    assert (
        str(error.value)
        == "plain.zarr: attributes: no 'transdex_dataset' entry, expected a dataset written by DatasetWriter"
    )
    with pytest.raises(FormatError, match="missing.zarr: not a folder, expected a zarr dataset folder"):
        DatasetReader.open(tmp_path / "missing.zarr")


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_an_append_reads_only_the_frames_past_the_last_whole_block(tmp_path, monkeypatch, zarr_format):
    """The statistics pass resumes from the state the last commit left (stats_state/): appending N sessions one
    by one reads each frame about once, not N times, and the bytes are those of writing them all at once."""
    monkeypatch.setattr(
        dataset_zarr, "_STATS_BLOCK_BYTES", 2048
    )  # the point cloud's blocks: one chunk, 4 frames
    episodes = [_episode(seed, n) for seed, n in enumerate((13, 9, 11))]
    path = _write(tmp_path / "demo.zarr", episodes[:1], zarr_format)
    read: list[int] = []
    update = RunningStats.update
    monkeypatch.setattr(
        RunningStats,
        "update",
        lambda self, values: (
            read.append(len(values) // 16 if values.shape[1] == 6 else 0) or update(self, values)
        ),
    )
    for index, episode in enumerate(episodes[1:], start=1):
        with DatasetWriter.append_to(path) as writer:
            writer.add_episode(episode, _info(index))
    assert sum(read) == (22 - 12) + (
        33 - 20
    )  # point-cloud frames read: from the last whole block (12, 20) on
    direct = _write(tmp_path / "direct" / "demo.zarr", episodes, zarr_format)
    assert {name: digest for name, (_, digest) in _files(path).items()} == {
        name: digest for name, (_, digest) in _files(direct).items()
    }
    # A state that no longer matches the dataset (here: a wrong length) is not used: every frame is read.
    index = path / dataset_zarr.STATS_STATE / "index.json"
    index.write_text(index.read_text().replace('"num_frames": 33', '"num_frames": 1'))
    read.clear()
    with DatasetWriter.append_to(path) as writer:
        writer.add_episode(_episode(9, 4), _info(3))
    assert sum(read) == 37
