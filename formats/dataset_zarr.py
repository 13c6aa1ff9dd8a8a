"""The training dataset: a zarr folder in the DP3 / diffusion_policy ReplayBuffer layout.

Examples:
    with DatasetWriter.create("pour.zarr", {"state": ((22,), "float32")}, rig_document) as writer:
        for frame in frames:                      # frame: {"state": (22,) float32}
            writer.add_frame(frame)
        writer.save_episode(EpisodeInfo("session_01", "pour", True, "sha256:...", {}))
    # leaving the block calls finalize(): statistics, metadata, then the rename into place

    reader = DatasetReader.open("pour.zarr")
    episode = reader.get_episode(0)               # {"state": (T, 22) float32}

Layout, metadata and the cost of appending: docs/formats/dataset.md.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import shutil
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import numpy.typing as npt
import zarr

from formats.atomic import atomic_path
from formats.dataset_staging import DATA, _remove_stale_staging, _stage_copy
from formats.decoding import decoding
from formats.errors import ConfigError, FormatError
from formats.rig import Rig, rig_from_document
from formats.schema import check_numbers
from formats.stats import STAT_NAMES, RunningStats, stats_to_dict
from formats.zarr_read import open_group, read_array

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
ATTRIBUTE = "transdex_dataset"  # the one entry of the root group's attributes
META = "meta"
EPISODE_ENDS = (
    "episode_ends"  # meta/episode_ends: cumulative exclusive ends, as diffusion_policy's ReplayBuffer
)
EPISODE_FIELDS = ("index", "source_session", "task", "success", "source_checksum", "num_frames", "extra")
_KEY_PATTERN = re.compile(r"[A-Za-z0-9_]+")
_STATS_BLOCK_BYTES = (
    32 * 2**20
)  # frames read per step of the statistics pass: memory bound, not dataset-sized
_ENDS_CHUNK = 4096  # episodes per chunk of meta/episode_ends
# The statistics pass's state after its last whole block, per key: the next append resumes from it instead of
# reading every frame again (which made appending N sessions one by one cost O(N^2)). Outside data/ and meta/,
# which DP3's and diffusion_policy's ReplayBuffer read; derived data, rebuilt when missing or not matching.
STATS_STATE = "stats_state"  # a folder of .npy files, not a zarr group
_STATE_FIELDS = ("count", "min", "max", "mean", "m2", "priority", "reservoir")


@dataclass(frozen=True)
class Feature:
    """One array of the dataset: the shape and dtype of a single frame, plus optional units and frame."""

    shape: tuple[int, ...]
    dtype: str  # numpy dtype name: "float32", "int64", "bool", ...
    units: str | None = None  # e.g. "m", "N", "rad"
    frame: str | None = None  # coordinate frame, e.g. "base"

    @property
    def num_channels(self) -> int:
        """Channels of the statistics: the size of the last axis (1 for a scalar per frame)."""
        return self.shape[-1] if self.shape else 1


@dataclass(frozen=True)
class EpisodeInfo:
    """Where an episode came from; stored per episode in the metadata."""

    source_session: str  # raw session id, used to resume a conversion
    task: str  # one of transdex.keys.TASKS for the paper's data
    success: bool
    source_checksum: str  # checksum of the raw session, to notice a changed source
    extra: Mapping[str, Any] = field(default_factory=dict)  # JSON values only


@dataclass(frozen=True)
class Compression:
    """Blosc settings of every data array (None in place of this: uncompressed)."""

    cname: str = "zstd"  # DP3's setting; confirmed by benchmarks/dataset_chunking.py
    clevel: int = 3
    shuffle: bool = True  # byte shuffle: float32 compresses about 1.3x better with it

    def codec(self, zarr_format: int) -> Any:
        if zarr_format == 2:
            shuffle = numcodecs.Blosc.SHUFFLE if self.shuffle else numcodecs.Blosc.NOSHUFFLE
            return numcodecs.Blosc(cname=self.cname, clevel=self.clevel, shuffle=shuffle)
        shuffle = "shuffle" if self.shuffle else "noshuffle"
        return zarr.codecs.BloscCodec(cname=self.cname, clevel=self.clevel, shuffle=shuffle)


class DatasetWriter:
    """Build a dataset with ``create`` / ``append_to``, ``add_frame`` / ``add_episode``, ``save_episode``, ``finalize``.

    Everything is written into a temporary sibling folder and renamed into place by ``finalize``; until
    then the target path holds nothing (create) or the old dataset, unchanged (append).
    """

    def __init__(
        self,
        path: Path,
        swap: contextlib.AbstractContextManager[Path],
        staging: Path,
        shape_meta: dict[str, Feature],
        rig_document: dict[str, Any],
        episodes: list[dict[str, Any]],
        resume: dict[str, tuple[int, RunningStats]] | None = None,
    ):
        # Use the named constructors; this only stores what they prepared.
        self.path = path
        self.shape_meta = shape_meta
        self._swap = swap
        self._staging = staging
        group = zarr.open_group(staging, mode="r+")
        self._arrays = {key: group[DATA][key] for key in shape_meta}
        self._ends = group[META][EPISODE_ENDS]
        self._rig = rig_document
        self._episodes = episodes
        self._frames: dict[str, list[np.ndarray]] = {key: [] for key in shape_meta}
        self._resume = resume or {}  # per key: (frames, the statistics pass's state after them)
        self._closed = False

    @classmethod
    def create(
        cls,
        path: str | Path,
        shape_meta: Mapping[str, Feature | tuple[tuple[int, ...], str]],
        rig_document: Mapping[str, Any],
        zarr_format: int = 2,
        chunk_frames: int = 100,
        compression: Compression | None = Compression(),
    ) -> DatasetWriter:
        """Start a new dataset at ``path`` (which must not exist) with one array per ``shape_meta`` key.

        ``zarr_format=2`` (default) is what zarr-2.x loaders (DP3, diffusion_policy) read.
        ``chunk_frames``: frames per chunk along time (DP3's 100, confirmed by the chunking benchmark).
        """
        path = Path(path)
        features = _check_shape_meta(shape_meta)
        if zarr_format not in (2, 3):
            raise ConfigError("zarr_format", f"{zarr_format!r}, expected 2 or 3")
        if chunk_frames < 1:
            raise ConfigError("chunk_frames", f"{chunk_frames!r}, expected an integer >= 1")
        rig = _json_normalised(rig_document, path, "rig_document")
        _remove_stale_staging(path)
        if path.exists():
            raise FormatError(
                path, None, "already exists", "a new path (DatasetWriter.append_to adds episodes)"
            )
        swap = atomic_path(path)
        staging = swap.__enter__()
        try:
            group = zarr.open_group(staging, mode="w", zarr_format=zarr_format)
            data = group.create_group(DATA)
            codec = None if compression is None else compression.codec(zarr_format)
            for key, feature in features.items():
                data.create_array(
                    key,
                    shape=(0, *feature.shape),
                    chunks=(chunk_frames, *feature.shape),
                    dtype=feature.dtype,
                    compressors=codec,
                    fill_value=0,
                )
            group.create_group(META).create_array(
                EPISODE_ENDS, shape=(0,), chunks=(_ENDS_CHUNK,), dtype="int64", compressors=None, fill_value=0
            )
            writer = cls(path, swap, staging, features, rig, [])
        except BaseException as error:
            swap.__exit__(type(error), error, error.__traceback__)
            raise
        logger.info("creating %s (zarr v%d, %d frames per chunk)", path, zarr_format, chunk_frames)
        return writer

    @classmethod
    def append_to(cls, path: str | Path) -> DatasetWriter:
        """Open the dataset at ``path`` to add episodes; shape_meta, rig, format and chunking come from it.

        Copy-on-write: complete chunks are hard-linked into the staging folder, the rest is copied, so
        the original is never written and stays exactly as it was if this writer fails or is killed.
        """
        path = Path(path)
        _remove_stale_staging(path)
        reader = DatasetReader.open(path)
        sealed = {key: reader.num_frames // array.chunks[0] for key, array in reader.data.items()}
        swap = atomic_path(path)
        staging = swap.__enter__()
        try:
            links = _stage_copy(path, staging, sealed)
            episodes = [
                _episode_document(i, info, int(n))
                for i, (info, n) in enumerate(zip(reader.episodes, np.diff(reader.episode_ends, prepend=0)))
            ]
            resume = _read_stats_state(staging, reader.num_frames, reader.shape_meta)
            writer = cls(path, swap, staging, dict(reader.shape_meta), reader.rig_document, episodes, resume)
        except BaseException as error:
            swap.__exit__(type(error), error, error.__traceback__)
            raise
        logger.info("appending to %s (%d episodes, %d chunk files linked)", path, reader.num_episodes, links)
        return writer

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: Any) -> None:
        if self._closed:
            return
        if exc is not None:
            self.abort()
            return
        try:
            self.finalize()
        except BaseException:
            self.abort()
            raise

    @property
    def num_episodes(self) -> int:
        """Episodes saved so far, including those of the dataset appended to."""
        return len(self._episodes)

    def add_frame(self, frame: Mapping[str, npt.ArrayLike]) -> None:
        """Buffer one frame of the current episode: one array of the declared shape and dtype per key.

        The arrays are copied; ``frame`` is not changed.
        """
        self._check_open()
        where = f"episode {self.num_episodes}, frame {len(self._frames[next(iter(self._frames))])}"
        _check_keys(self.path, where, frame.keys(), self.shape_meta)
        checked = {
            key: _check_array(self.path, f"{where}, {key!r}", frame[key], feature.shape, feature)
            for key, feature in self.shape_meta.items()
        }
        for key, value in checked.items():
            self._frames[key].append(np.array(value, copy=True))

    def save_episode(self, info: EpisodeInfo) -> None:
        """Write the frames added since the last episode as one episode."""
        self._check_open()
        num_frames = len(self._frames[next(iter(self._frames))])
        if num_frames == 0:
            raise FormatError(
                self.path,
                f"episode {self.num_episodes}",
                "no frames added",
                "add_frame() before save_episode()",
            )
        self._write_episode({key: np.stack(values) for key, values in self._frames.items()}, info, num_frames)
        self._frames = {key: [] for key in self.shape_meta}

    def add_episode(self, arrays: Mapping[str, npt.ArrayLike], info: EpisodeInfo) -> None:
        """Write one whole episode at once: per key an array (T, *shape), the same T >= 1 for all keys."""
        self._check_open()
        where = f"episode {self.num_episodes}"
        if any(self._frames.values()):
            raise FormatError(
                self.path, where, "frames added but not saved", "save_episode() before add_episode()"
            )
        _check_keys(self.path, where, arrays.keys(), self.shape_meta)
        first = next(iter(self.shape_meta))
        num_frames = int(np.shape(arrays[first])[0]) if np.ndim(arrays[first]) else 0
        if num_frames == 0:
            raise FormatError(self.path, f"{where}, {first!r}", "no frames", "an array (T, ...) with T >= 1")
        checked = {
            key: _check_array(
                self.path, f"{where}, {key!r}", arrays[key], (num_frames, *feature.shape), feature
            )
            for key, feature in self.shape_meta.items()
        }
        self._write_episode(checked, info, num_frames)

    def finalize(self) -> Path:
        """Compute statistics over every episode, write the metadata and rename the dataset into place."""
        self._check_open()
        pending = len(self._frames[next(iter(self._frames))])
        if pending:
            raise FormatError(
                self.path,
                f"episode {self.num_episodes}",
                f"{pending} frames added but not saved",
                "save_episode() before finalize()",
            )
        document = {
            "format_version": FORMAT_VERSION,
            "created_by": _created_by(),
            "rig": self._rig,
            "shape_meta": {key: _feature_document(f) for key, f in self.shape_meta.items()},
            "episodes": self._episodes,
        }
        passes = {
            key: _array_stats(array, self.shape_meta[key], self._resume.get(key))
            for key, array in self._arrays.items()
            if array.shape[0] > 0
        }
        document["stats"] = {key: stats for key, (stats, _) in passes.items()}
        _write_stats_state(
            self._staging,
            {key: state for key, (_, state) in passes.items()},
            int(self._ends[-1]) if self._ends.shape[0] else 0,
        )
        group = zarr.open_group(self._staging, mode="r+")
        group.attrs[ATTRIBUTE] = _json_normalised(document, self.path, ATTRIBUTE)
        self._closed = True
        self._swap.__exit__(None, None, None)
        logger.info("wrote %s: %d episodes", self.path, self.num_episodes)
        return self.path

    def abort(self) -> None:
        """Discard everything written by this writer; the target path is left as it was."""
        if self._closed:
            return
        self._closed = True
        error = _Aborted()
        self._swap.__exit__(_Aborted, error, None)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{self.path.name}: writer already finalized or aborted")

    def _write_episode(self, arrays: Mapping[str, np.ndarray], info: EpisodeInfo, num_frames: int) -> None:
        document = _episode_document(
            self.num_episodes, _check_info(self.path, self.num_episodes, info), num_frames
        )
        try:
            start = int(self._ends[-1]) if self.num_episodes else 0
            for key, array in self._arrays.items():
                array.resize((start + num_frames, *array.shape[1:]))
                array[start:] = arrays[key]
            self._ends.resize((self.num_episodes + 1,))
            self._ends[self.num_episodes] = start + num_frames
        except BaseException:
            # A half-written episode cannot be finalized: drop the staging folder, the target is untouched.
            self.abort()
            raise
        self._episodes.append(document)


class _Aborted(Exception):
    """Thrown into the staging context to make it discard the temporary folder."""


class DatasetReader:
    """A validated dataset; arrays are read lazily through ``data[key]`` (zarr arrays)."""

    def __init__(
        self,
        path: Path,
        group: zarr.Group,
        document: dict[str, Any],
        shape_meta: dict[str, Feature],
        episode_ends: npt.NDArray[np.int64],
        episodes: list[EpisodeInfo],
    ):
        # Use DatasetReader.open; this only stores what it validated.
        self.path = path
        self.zarr_format: int = group.metadata.zarr_format
        self.data: dict[str, zarr.Array] = {key: group[DATA][key] for key in shape_meta}
        self.shape_meta = shape_meta
        self.episode_ends = episode_ends
        self.episodes = episodes
        self.rig_document: dict[str, Any] = document["rig"]
        self.created_by: str = document["created_by"]
        self.stats: dict[str, dict[str, npt.NDArray[np.float64]]] = {
            key: {name: np.asarray(values, dtype=np.float64) for name, values in entry.items()}
            for key, entry in document["stats"].items()
        }

    @classmethod
    def open(cls, path: str | Path) -> DatasetReader:
        """Open and validate the dataset at ``path``; the first fault found raises a one-line FormatError."""
        path = Path(path)
        if not path.is_dir():
            raise FormatError(path, None, "not a folder", "a zarr dataset folder")
        group = open_group(path, "a zarr dataset folder")
        document = group.attrs.get(ATTRIBUTE)
        if not isinstance(document, dict):
            raise FormatError(
                path, "attributes", f"no {ATTRIBUTE!r} entry", "a dataset written by DatasetWriter"
            )
        version = document.get("format_version")
        if version != FORMAT_VERSION:
            raise FormatError(
                path, f"{ATTRIBUTE}.format_version", f"unsupported version {version!r}", str(FORMAT_VERSION)
            )
        fields = {"created_by": str, "rig": dict, "shape_meta": dict, "episodes": list, "stats": dict}
        for name, kind in fields.items():
            if not isinstance(document.get(name), kind):
                raise FormatError(
                    path, f"{ATTRIBUTE}.{name}", "missing or of the wrong type", f"a JSON {kind.__name__}"
                )
        check_numbers(document, path, (ATTRIBUTE,))
        shape_meta = {
            key: _parse_feature(path, key, entry) for key, entry in sorted(document["shape_meta"].items())
        }
        with decoding(path, "zarr arrays as the dataset's metadata declares them"):
            num_frames = _check_arrays(path, group, shape_meta)
            episode_ends = _check_episode_ends(path, group, num_frames)
        episodes = _parse_episodes(path, document["episodes"], episode_ends)
        _check_stats(path, document["stats"], shape_meta, num_frames)
        return cls(path, group, document, shape_meta, episode_ends, episodes)

    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def num_frames(self) -> int:
        """T_total: frames of all episodes together, the length of every ``data`` array."""
        return int(self.episode_ends[-1]) if self.num_episodes else 0

    def episode_slice(self, index: int) -> slice:
        """Frames of episode ``index`` along the time axis of every ``data`` array."""
        if not 0 <= index < self.num_episodes:
            raise IndexError(f"{self.path.name}: episode {index}, expected 0 <= index < {self.num_episodes}")
        start = int(self.episode_ends[index - 1]) if index else 0
        return slice(start, int(self.episode_ends[index]))

    def get_episode(self, index: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """The arrays (T, *shape) of episode ``index``, for ``keys`` (default: all, sorted)."""
        frames = self.episode_slice(index)
        chosen = list(self.shape_meta) if keys is None else list(keys)
        unknown = [key for key in chosen if key not in self.data]
        if unknown:
            raise KeyError(f"{self.path.name}: key {unknown[0]!r}, expected one of {', '.join(self.data)}")
        return {key: read_array(self.path, self.data[key], f"{DATA}/{key}", frames) for key in chosen}

    def rig(self) -> Rig:
        """The rig the dataset was converted with, validated as its own file would be; URDF references of the
        default rig (``pybullet_data:``, ``generated``) resolve anywhere, relative ones from the dataset's folder."""
        return rig_from_document(self.rig_document, self.path / "rig.yaml")

    def source_sessions(self) -> dict[str, str]:
        """Raw sessions already in the dataset, each with its checksum (to resume a conversion)."""
        return {info.source_session: info.source_checksum for info in self.episodes}


# --- Validation at the boundary -------------------------------------------------------------------


def _check_shape_meta(shape_meta: Mapping[str, Feature | tuple[tuple[int, ...], str]]) -> dict[str, Feature]:
    if not shape_meta:
        raise ConfigError("shape_meta", "empty, expected at least one key")
    features = {}
    for key in sorted(shape_meta):
        value = shape_meta[key]
        feature = value if isinstance(value, Feature) else Feature(tuple(value[0]), value[1])
        if not _KEY_PATTERN.fullmatch(key):
            raise ConfigError(f"shape_meta.{key}", "key is not made of letters, digits and '_'")
        if not all(isinstance(n, int | np.integer) and n >= 1 for n in feature.shape):
            raise ConfigError(f"shape_meta.{key}", f"shape {feature.shape}, expected positive integers")
        dtype = np.dtype(feature.dtype)
        if dtype.kind not in "biuf":
            raise ConfigError(
                f"shape_meta.{key}", f"dtype {feature.dtype!r}, expected bool, integer or float"
            )
        features[key] = Feature(
            tuple(int(n) for n in feature.shape), dtype.name, feature.units, feature.frame
        )
    return features


def _check_keys(path: Path, where: str, keys: Iterable[str], shape_meta: Mapping[str, Feature]) -> None:
    given = set(keys)
    expected = ", ".join(shape_meta)
    for key in shape_meta:
        if key not in given:
            raise FormatError(path, where, f"missing key {key!r}", f"the keys {expected}")
    unknown = sorted(map(str, given - set(shape_meta)))
    if unknown:
        raise FormatError(path, where, f"unknown key {unknown[0]!r}", f"only the keys {expected}")


def _check_array(
    path: Path, where: str, value: npt.ArrayLike, shape: tuple[int, ...], feature: Feature
) -> np.ndarray:
    array = np.asarray(value)
    if array.shape != shape:
        raise FormatError(path, where, f"shape {array.shape}", f"{shape}")
    if array.dtype != np.dtype(feature.dtype):
        raise FormatError(path, where, f"dtype {array.dtype.name}", feature.dtype)
    if array.dtype.kind == "f":
        finite = np.isfinite(array)
        if not finite.all():
            index = tuple(int(i) for i in np.argwhere(~finite)[0])
            raise FormatError(
                path, where, f"non-finite value {array[index]} at index {index}", "finite values"
            )
    return array


def _check_info(path: Path, index: int, info: EpisodeInfo) -> EpisodeInfo:
    where = f"episode {index}"
    for name in ("source_session", "task", "source_checksum"):
        if not isinstance(getattr(info, name), str) or not getattr(info, name):
            raise FormatError(path, f"{where}, {name}", f"{getattr(info, name)!r}", "a non-empty string")
    if not isinstance(info.success, bool | np.bool_):
        raise FormatError(path, f"{where}, success", f"{info.success!r}", "True or False")
    extra = _json_normalised(dict(info.extra), path, f"{where}, extra")
    return EpisodeInfo(info.source_session, info.task, bool(info.success), info.source_checksum, extra)


def _check_arrays(path: Path, group: zarr.Group, shape_meta: Mapping[str, Feature]) -> int:
    if DATA not in group or META not in group:
        raise FormatError(
            path, None, f"no {DATA!r} or {META!r} group", "the ReplayBuffer layout data/ and meta/"
        )
    present = set(group[DATA].array_keys())
    for key in shape_meta:
        if key not in present:
            raise FormatError(path, f"{DATA}/{key}", "missing", "an array for every shape_meta key")
    undeclared = sorted(present - set(shape_meta))
    if undeclared:
        raise FormatError(
            path, f"{DATA}/{undeclared[0]}", "not declared in shape_meta", f"only {', '.join(shape_meta)}"
        )
    reference, length = None, 0
    for key, feature in shape_meta.items():
        array = group[DATA][key]
        if array.shape[1:] != feature.shape or array.dtype != np.dtype(feature.dtype):
            raise FormatError(
                path,
                f"{DATA}/{key}",
                f"frames of shape {array.shape[1:]} and dtype {array.dtype}",
                f"{feature.shape} and {feature.dtype} as in shape_meta",
            )
        if reference is None:
            reference, length = key, array.shape[0]
        elif array.shape[0] != length:
            raise FormatError(
                path,
                f"{DATA}/{key}",
                f"length {array.shape[0]}",
                f"{length} (the length of {DATA}/{reference})",
            )
    return length


def _check_episode_ends(path: Path, group: zarr.Group, num_frames: int) -> npt.NDArray[np.int64]:
    where = f"{META}/{EPISODE_ENDS}"
    if EPISODE_ENDS not in group[META]:
        raise FormatError(path, where, "missing", "an int64 array of cumulative episode ends")
    array = group[META][EPISODE_ENDS]
    if not isinstance(array, zarr.Array):
        raise FormatError(
            path, where, "not a zarr array (damaged .zarray?)", "an int64 array of cumulative episode ends"
        )
    if array.ndim != 1 or array.dtype != np.int64:
        raise FormatError(path, where, f"shape {array.shape} and dtype {array.dtype}", "a 1-D int64 array")
    ends = read_array(path, array, where)
    for i, end in enumerate(ends):
        previous = int(ends[i - 1]) if i else 0
        if end <= previous:
            raise FormatError(
                path, where, f"{int(end)} at episode {i} after {previous}", "strictly increasing ends"
            )
    last = int(ends[-1]) if ends.size else 0
    if last != num_frames:
        raise FormatError(path, where, f"last end {last}", f"{num_frames} (the length of every {DATA} array)")
    return ends


def _parse_feature(path: Path, key: str, entry: Any) -> Feature:
    where = f"{ATTRIBUTE}.shape_meta.{key}"
    expected = '{"shape": [int, ...], "dtype": a numpy dtype name}'
    if not (
        isinstance(entry, dict)
        and isinstance(entry.get("shape"), list)
        and isinstance(entry.get("dtype"), str)
    ):
        raise FormatError(path, where, f"{entry!r}", expected)
    try:
        np.dtype(entry["dtype"])
    except TypeError:
        raise FormatError(path, where, f"dtype {entry['dtype']!r}", expected) from None
    if not all(isinstance(n, int) and n >= 1 for n in entry["shape"]):
        raise FormatError(path, where, f"shape {entry['shape']!r}", expected)
    return Feature(tuple(entry["shape"]), entry["dtype"], entry.get("units"), entry.get("frame"))


def _parse_episodes(path: Path, entries: list[Any], ends: npt.NDArray[np.int64]) -> list[EpisodeInfo]:
    if len(entries) != len(ends):
        raise FormatError(
            path,
            f"{ATTRIBUTE}.episodes",
            f"{len(entries)} entries",
            f"{len(ends)}, one per {META}/{EPISODE_ENDS} value",
        )
    episodes, checksums = [], {}
    for i, (entry, num_frames) in enumerate(zip(entries, np.diff(ends, prepend=0))):
        where = f"{ATTRIBUTE}.episodes.{i}"
        if not isinstance(entry, dict) or sorted(entry) != sorted(EPISODE_FIELDS):
            found = sorted(entry) if isinstance(entry, dict) else entry
            raise FormatError(path, where, f"fields {found!r}", ", ".join(EPISODE_FIELDS))
        if entry["index"] != i or entry["num_frames"] != num_frames:
            raise FormatError(
                path,
                where,
                f"index {entry['index']} with {entry['num_frames']} frames",
                f"index {i} with {int(num_frames)} frames (from {META}/{EPISODE_ENDS})",
            )
        info = EpisodeInfo(
            entry["source_session"], entry["task"], entry["success"], entry["source_checksum"], entry["extra"]
        )
        if checksums.setdefault(info.source_session, info.source_checksum) != info.source_checksum:
            raise FormatError(
                path,
                f"{where}.source_checksum",
                f"{info.source_checksum!r}",
                f"{checksums[info.source_session]!r} as in earlier episodes of {info.source_session!r}",
            )
        episodes.append(info)
    return episodes


def _check_stats(
    path: Path, stats: dict[str, Any], shape_meta: Mapping[str, Feature], num_frames: int
) -> None:
    expected = list(shape_meta) if num_frames else []
    if sorted(stats) != expected:
        raise FormatError(path, f"{ATTRIBUTE}.stats", f"keys {sorted(stats)}", f"{expected}")
    for key, entry in stats.items():
        channels = shape_meta[key].num_channels
        if (
            not isinstance(entry, dict)
            or sorted(entry) != sorted(STAT_NAMES)
            or any(not isinstance(v, list) or len(v) != channels for v in entry.values())
        ):
            raise FormatError(
                path,
                f"{ATTRIBUTE}.stats.{key}",
                "malformed",
                f"{', '.join(STAT_NAMES)}, each {channels} values",
            )


# --- Writing helpers ------------------------------------------------------------------------------


def _json_normalised(value: Any, path: Path, where: str) -> Any:
    """``value`` as plain JSON types with every object's keys sorted (same inputs, same bytes)."""
    try:
        return json.loads(json.dumps(value, sort_keys=True, allow_nan=False))
    except (TypeError, ValueError) as error:
        raise FormatError(path, where, f"not JSON ({error})", "JSON values with finite numbers") from None


def _feature_document(feature: Feature) -> dict[str, Any]:
    document: dict[str, Any] = {"shape": list(feature.shape), "dtype": feature.dtype}
    if feature.units is not None:
        document["units"] = feature.units
    if feature.frame is not None:
        document["frame"] = feature.frame
    return document


def _episode_document(index: int, info: EpisodeInfo, num_frames: int) -> dict[str, Any]:
    return {
        "index": index,
        "source_session": info.source_session,
        "task": info.task,
        "success": bool(info.success),
        "source_checksum": info.source_checksum,
        "num_frames": num_frames,
        "extra": dict(info.extra),
    }


def _array_stats(
    array: zarr.Array, feature: Feature, resume: tuple[int, RunningStats] | None
) -> tuple[dict[str, list[float]], tuple[int, RunningStats]]:
    """The statistics of ``array`` and the pass's state after its last whole block, for the next append;
    ``resume``: such a state from the last commit, whose frames an append has not changed."""
    # Blocks are whole chunks and about _STATS_BLOCK_BYTES: memory stays bounded, and the block
    # boundaries depend only on the array, so the float64 sums are the same bytes on every run, resumed or not.
    chunk = array.chunks[0]
    frame_bytes = max(1, int(np.prod(feature.shape)) * array.dtype.itemsize)
    step = max(1, _STATS_BLOCK_BYTES // (frame_bytes * chunk)) * chunk
    length = array.shape[0]
    if resume is not None and resume[0] % step == 0 and resume[0] <= length:
        start, stats = resume  # read for this pass alone: updated in place
    else:
        start, stats = 0, RunningStats(feature.num_channels)
    whole = length // step * step
    saved = (start, RunningStats.from_state(stats.state()))
    for block in range(start, length, step):
        stats.update(np.asarray(array[block : block + step]).reshape(-1, feature.num_channels))
        if block + step == whole:
            saved = (whole, RunningStats.from_state(stats.state()))
    return stats_to_dict(stats), saved


def _write_stats_state(staging: Path, states: dict[str, tuple[int, RunningStats]], num_frames: int) -> None:
    """``STATS_STATE``: ``<key>.<field>.npy`` for each field of each key's state and ``index.json`` with the
    frames each state covers and the dataset's length (a dataset appended to by another tool no longer
    matches, and its states are not used). Plain .npy files: a zarr array each cost 4 ms to create."""
    folder = staging / STATS_STATE
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir()
    for key, (_, stats) in states.items():
        for name, value in stats.state().items():
            np.save(folder / f"{key}.{name}.npy", value, allow_pickle=False)
    index = {"num_frames": num_frames, "frames": {key: frames for key, (frames, _) in states.items()}}
    (folder / "index.json").write_text(json.dumps(index, sort_keys=True) + "\n", encoding="utf-8")


def _read_stats_state(
    path: Path, num_frames: int, keys: Iterable[str]
) -> dict[str, tuple[int, RunningStats]]:
    """What ``_write_stats_state`` wrote for ``keys`` (the dataset's: no other name becomes a path), if it matches
    the dataset's ``num_frames``; {} otherwise."""
    folder = path / STATS_STATE
    try:
        index = json.loads((folder / "index.json").read_text(encoding="utf-8"))
        if index["num_frames"] != num_frames:
            return {}
        states = {}
        for key in keys:
            frames = index["frames"][key]
            state = {
                name: np.load(folder / f"{key}.{name}.npy", allow_pickle=False) for name in _STATE_FIELDS
            }
            states[key] = (int(frames), RunningStats.from_state(state))
        return states
    except (KeyError, ValueError, TypeError, OSError) as error:  # JSON and .npy errors are ValueErrors
        logger.info("%s: statistics state not used (%s); every frame is read", path, error)
        return {}


def _created_by() -> str:
    try:
        return f"transdex {metadata.version('transdex')}"
    except metadata.PackageNotFoundError:
        return "transdex (version unknown)"
