"""The pre-training corpus on disk: a zarr v2 group written chunk by chunk, and its validation.

Layout (S = num_grasps x variants_per_grasp samples; grasp g owns samples [g V, (g + 1) V))::

    corpus.zarr/
      .zattrs                      transdex_corpus: {format_version: 1, categories, held_out_category,
                                   num_samples, num_grasps, variants_per_grasp, seed, config, splits}
      samples/input_points         (S, n, 3) float32  noisy hand + object cloud, m, grasp (palm) frame
      samples/input_is_object      (S, n)    bool     True on the object's points
      samples/object_points        (S, m, 3) float32  ground-truth object surface, same frame
      samples/category             (S,)      int16    index into categories
      samples/shape_index          (S,)      int32
      samples/split                (S,)      uint8    0 train, 1 val, 2 test_unseen_shapes, 3 test_unseen_category
      samples/grasp_index          (S,)      int64
      progress/chunk_done          (C,)      uint8    1 once every sample of chunk c is written

Chunks hold ``chunk_grasps`` whole grasps (64 samples by default) along S: a training step reads
random samples, and decoding one 64-sample chunk of input points (1.5 MB raw, Blosc zstd) costs
about a millisecond, while a corpus of 100k samples stays at about 1,600 files per array. Writers
own whole chunks, so two processes never touch the same file, and a chunk counts only once its
``chunk_done`` entry (its own file, written after the data) exists: a killed run leaves at worst a
chunk that is rewritten on resume. zarr's local store writes each file through a rename.

formats/ never imports torch or pybullet; this module is numpy and zarr only.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import numpy.typing as npt
import zarr

from formats.decoding import decoding
from formats.errors import FormatError
from formats.schema import check_numbers
from formats.zarr_read import open_group, read_array

logger = logging.getLogger(__name__)

CORPUS_ATTR = "transdex_corpus"
FORMAT_VERSION = 1
SAMPLES, PROGRESS, CHUNK_DONE = "samples", "progress", "chunk_done"
SPLITS = ("train", "val", "test_unseen_shapes", "test_unseen_category")  # codes 0..3
# The names that select samples by split, and their codes: each split, and "test" for both unseen ones.
SPLIT_SELECTIONS = {**{name: (code,) for code, name in enumerate(SPLITS)}, "test": (2, 3)}
META_KEYS = (
    "format_version",
    "categories",
    "held_out_category",
    "num_samples",
    "num_grasps",
    "variants_per_grasp",
    "chunk_grasps",
    "num_input_points",
    "num_object_points",
    "seed",
    "config",
    "splits",
)
_CODEC = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)  # DP3's setting


def sample_arrays(n: int, m: int) -> dict[str, tuple[type, tuple[int, ...]]]:
    """Every sample array: (dtype, per-sample shape)."""
    return {
        "input_points": (np.float32, (n, 3)),
        "input_is_object": (np.bool_, (n,)),
        "object_points": (np.float32, (m, 3)),
        "category": (np.int16, ()),
        "shape_index": (np.int32, ()),
        "split": (np.uint8, ()),
        "grasp_index": (np.int64, ()),
    }


@dataclass(frozen=True)
class CorpusLayout:
    """Sizes that fix the corpus's arrays and chunks."""

    num_grasps: int
    variants_per_grasp: int
    chunk_grasps: int
    num_input_points: int
    num_object_points: int

    @property
    def num_samples(self) -> int:
        """S = grasps x variants."""
        return self.num_grasps * self.variants_per_grasp

    @property
    def chunk_samples(self) -> int:
        """Samples per chunk along S."""
        return self.chunk_grasps * self.variants_per_grasp

    @property
    def num_chunks(self) -> int:
        """Chunks along S (the last may be partial)."""
        return -(-self.num_grasps // self.chunk_grasps)

    def chunk_grasp_range(self, chunk: int) -> range:
        """Grasp indices of ``chunk``."""
        return range(chunk * self.chunk_grasps, min((chunk + 1) * self.chunk_grasps, self.num_grasps))

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> CorpusLayout:
        """The layout recorded in the root attributes."""
        return cls(
            int(meta["num_grasps"]),
            int(meta["variants_per_grasp"]),
            int(meta["chunk_grasps"]),
            int(meta["num_input_points"]),
            int(meta["num_object_points"]),
        )


@dataclass(frozen=True)
class CorpusInfo:
    """What ``validate_corpus`` found: sizes, metadata and which grasps are still missing."""

    path: Path
    layout: CorpusLayout
    categories: tuple[str, ...]
    held_out_category: str
    seed: int
    splits: dict[str, int]
    chunks_done: int
    missing_grasps: tuple[tuple[int, int], ...]  # [start, stop) ranges of grasps not written yet

    @property
    def complete(self) -> bool:
        """True when every grasp is written."""
        return not self.missing_grasps


def create_corpus(path: str | Path, layout: CorpusLayout, meta: Mapping[str, Any]) -> bool:
    """Create the empty corpus at ``path``, or join one that exists with the very same metadata.

    The group is built in a temporary sibling and renamed into place; a rename onto a folder that
    another shard created meanwhile fails, so two creators never overwrite each other (which is why
    this does not use ``formats.atomic.atomic_path``, whose rename replaces an existing target).
    Returns True when this call created it. ``meta`` must hold every key of ``META_KEYS``.
    """
    path = Path(path)
    meta = json.loads(json.dumps(dict(meta)))  # plain JSON values, exactly as they will read back
    missing = [key for key in META_KEYS if key not in meta]
    if missing:
        raise ValueError(f"corpus metadata lacks {missing}")
    if not path.exists():
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        root = zarr.open_group(tmp, mode="w", zarr_format=2)
        samples = root.create_group(SAMPLES)
        for name, (dtype, shape) in sample_arrays(layout.num_input_points, layout.num_object_points).items():
            samples.create_array(
                name,
                shape=(layout.num_samples, *shape),
                chunks=(layout.chunk_samples, *shape),
                dtype=dtype,
                compressors=_CODEC,
                fill_value=0,
            )
        root.create_group(PROGRESS).create_array(
            CHUNK_DONE,
            shape=(layout.num_chunks,),
            chunks=(1,),
            dtype=np.uint8,
            compressors=None,
            fill_value=0,
        )
        root.attrs[CORPUS_ATTR] = meta
        try:
            os.rename(tmp, path)
            logger.info(
                "created corpus %s: %d samples in %d chunks", path, layout.num_samples, layout.num_chunks
            )
            return True
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
    found = read_meta(path)
    for key in META_KEYS:
        if found.get(key) != meta[key]:
            raise FormatError(
                path,
                f"attrs.{CORPUS_ATTR}.{key}",
                f"{json.dumps(found.get(key))[:80]} differs from this run's",
                "the same seed, grasp count and config to continue a corpus",
            )
    return False


def read_meta(path: str | Path) -> dict[str, Any]:
    """The root ``transdex_corpus`` attributes (FormatError if the folder is no corpus)."""
    path = Path(path)
    if not path.is_dir():
        raise FormatError(path, None, "no such corpus folder", "a corpus.zarr folder")
    root = open_group(path, "a corpus.zarr folder", zarr_format=2)
    meta = root.attrs.get(CORPUS_ATTR)
    if not isinstance(meta, dict):
        raise FormatError(path, f"attrs.{CORPUS_ATTR}", "missing", "the corpus metadata object")
    check_numbers(meta, path, (f"attrs.{CORPUS_ATTR}",))
    return dict(meta)


def write_chunk(
    path: str | Path, layout: CorpusLayout, chunk: int, arrays: Mapping[str, npt.NDArray[Any]]
) -> None:
    """Write every sample array of ``chunk`` (whole chunk files), then mark the chunk done."""
    path = Path(path)
    grasps = layout.chunk_grasp_range(chunk)
    region = slice(grasps.start * layout.variants_per_grasp, grasps.stop * layout.variants_per_grasp)
    for name, (dtype, shape) in sample_arrays(layout.num_input_points, layout.num_object_points).items():
        value = np.asarray(arrays[name])
        expected = (region.stop - region.start, *shape)
        if value.shape != expected or value.dtype != dtype:
            raise ValueError(
                f"chunk {chunk} {name}: {value.dtype}{value.shape}, expected {np.dtype(dtype)}{expected}"
            )
        zarr.open_array(path / SAMPLES / name, mode="r+", zarr_format=2)[region] = value
    zarr.open_array(path / PROGRESS / CHUNK_DONE, mode="r+", zarr_format=2)[chunk] = 1


def done_chunks(path: str | Path, layout: CorpusLayout) -> npt.NDArray[np.bool_]:
    """(C,) True for the chunks whose every sample is written."""
    path = Path(path)
    with decoding(path, "a corpus.zarr folder", f"{PROGRESS}/{CHUNK_DONE}"):
        array = zarr.open_array(path / PROGRESS / CHUNK_DONE, mode="r", zarr_format=2)
    done = read_array(path, array, f"{PROGRESS}/{CHUNK_DONE}")
    return done[: layout.num_chunks] == 1


def _missing_ranges(layout: CorpusLayout, done: npt.NDArray[np.bool_]) -> tuple[tuple[int, int], ...]:
    ranges: list[list[int]] = []
    for chunk in np.flatnonzero(~done):
        grasps = layout.chunk_grasp_range(int(chunk))
        if ranges and ranges[-1][1] == grasps.start:
            ranges[-1][1] = grasps.stop
        else:
            ranges.append([grasps.start, grasps.stop])
    return tuple((a, b) for a, b in ranges)


def open_corpus(path: str | Path) -> tuple[dict[str, Any], CorpusLayout, dict[str, Any]]:
    """Check a corpus's metadata and layout (keys, version, categories, sizes, every sample array's dtype,
    shape and chunking) without reading sample values; return its metadata, layout and sample arrays
    (zarr arrays by name). The first fault raises a one-line ``FormatError``."""
    path = Path(path)
    meta = read_meta(path)
    field = f"attrs.{CORPUS_ATTR}"
    missing = [key for key in META_KEYS if key not in meta]
    if missing:
        raise FormatError(path, f"{field}.{missing[0]}", "missing", "every corpus metadata key")
    if meta["format_version"] != FORMAT_VERSION:
        raise FormatError(path, f"{field}.format_version", f"{meta['format_version']!r}", str(FORMAT_VERSION))
    categories = meta["categories"]
    if not isinstance(categories, list) or not categories or not all(isinstance(c, str) for c in categories):
        raise FormatError(path, f"{field}.categories", f"{categories!r}", "a non-empty list of names")
    held_out = meta["held_out_category"]
    if held_out not in categories:
        raise FormatError(path, f"{field}.held_out_category", f"{held_out!r}", "one of the categories")
    try:
        layout = CorpusLayout.from_meta(meta)
    except (TypeError, ValueError):
        raise FormatError(path, field, "sizes are not integers", "integer sizes") from None
    if meta["num_samples"] != layout.num_samples:
        raise FormatError(
            path,
            f"{field}.num_samples",
            f"{meta['num_samples']}",
            f"{layout.num_samples} (num_grasps x variants_per_grasp)",
        )
    root = open_group(path, "a corpus.zarr folder", zarr_format=2)
    arrays = {}
    for name, (dtype, shape) in sample_arrays(layout.num_input_points, layout.num_object_points).items():
        key = f"{SAMPLES}/{name}"
        if key not in root:
            raise FormatError(path, key, "missing", f"a {np.dtype(dtype).name} array")
        with decoding(path, "zarr v2 array metadata", key):
            array = root[key]
        if not isinstance(array, zarr.Array):
            raise FormatError(
                path, key, "not a zarr array (damaged .zarray?)", f"a {np.dtype(dtype).name} array"
            )
        if array.dtype != dtype:
            raise FormatError(path, key, f"dtype {array.dtype}", np.dtype(dtype).name)
        if array.shape != (layout.num_samples, *shape):
            raise FormatError(path, key, f"shape {array.shape}", f"{(layout.num_samples, *shape)}")
        if array.chunks[0] != layout.chunk_samples:
            raise FormatError(path, key, f"chunks of {array.chunks[0]} samples", f"{layout.chunk_samples}")
        arrays[name] = array
    if f"{PROGRESS}/{CHUNK_DONE}" not in root or root[f"{PROGRESS}/{CHUNK_DONE}"].shape != (
        layout.num_chunks,
    ):
        raise FormatError(
            path, f"{PROGRESS}/{CHUNK_DONE}", "missing or of the wrong length", f"({layout.num_chunks},)"
        )
    return meta, layout, arrays


def validate_corpus(
    path: str | Path, require_complete: bool = True, progress: Callable[[int], None] | None = None
) -> CorpusInfo:
    """Check a corpus's metadata, layout, dtypes, shapes, values and completeness; the first fault
    raises a one-line ``FormatError``. ``progress`` is called with the samples checked after each chunk."""
    path = Path(path)
    meta, layout, arrays = open_corpus(path)
    field = f"attrs.{CORPUS_ATTR}"
    categories, held_out = meta["categories"], meta["held_out_category"]
    done = done_chunks(path, layout)
    gaps = _missing_ranges(layout, done)
    if require_complete and gaps:
        first = gaps[0]
        raise FormatError(
            path,
            f"{PROGRESS}/{CHUNK_DONE}",
            f"{int((~done).sum())} of {layout.num_chunks} chunks "
            f"not written (first missing grasps {first[0]}-{first[1] - 1})",
            "every chunk written (continue with --resume)",
        )
    counts = np.zeros(len(SPLITS), dtype=np.int64)
    held_out_code = categories.index(held_out)
    variants = layout.variants_per_grasp
    for chunk in np.flatnonzero(done):
        grasps = layout.chunk_grasp_range(int(chunk))
        rows = slice(grasps.start * variants, grasps.stop * variants)
        _check_chunk(
            path,
            {name: read_array(path, array, f"{SAMPLES}/{name}", rows) for name, array in arrays.items()},
            rows.start,
            layout,
            len(categories),
            held_out_code,
            counts,
        )
        if progress is not None:
            progress(rows.stop - rows.start)
    splits = {name: int(count) for name, count in zip(SPLITS, counts)}
    if not gaps and splits != meta["splits"]:
        raise FormatError(
            path,
            f"{field}.splits",
            f"{meta['splits']} but the samples count {splits}",
            "counts that match samples/split",
        )
    logger.info(
        "corpus %s: %d samples, %d of %d chunks done",
        path,
        layout.num_samples,
        int(done.sum()),
        layout.num_chunks,
    )
    return CorpusInfo(
        path, layout, tuple(categories), held_out, int(meta["seed"]), splits, int(done.sum()), gaps
    )


def _check_chunk(
    path: Path,
    values: dict[str, npt.NDArray[Any]],
    start: int,
    layout: CorpusLayout,
    num_categories: int,
    held_out_code: int,
    counts: npt.NDArray[np.int64],
) -> None:
    for name in ("input_points", "object_points"):
        finite = np.isfinite(values[name]).all(axis=(1, 2))
        if not finite.all():
            raise FormatError(
                path,
                f"{SAMPLES}/{name}",
                f"sample {start + int(np.argmin(finite))} is not finite",
                "finite coordinates",
            )
    labels = values["input_is_object"]
    mixed = labels.any(axis=1) & ~labels.all(axis=1)
    if not mixed.all():
        raise FormatError(
            path,
            f"{SAMPLES}/input_is_object",
            f"sample {start + int(np.argmin(mixed))} has points of one kind only",
            "hand and object points in every sample",
        )
    category = values["category"]
    if category.min() < 0 or category.max() >= num_categories:
        raise FormatError(
            path, f"{SAMPLES}/category", f"index {int(category.max())}", f"in [0, {num_categories})"
        )
    split = values["split"]
    if split.max() >= len(SPLITS):
        raise FormatError(path, f"{SAMPLES}/split", f"code {int(split.max())}", f"< {len(SPLITS)}")
    wrong = (split == 3) != (category == held_out_code)
    if wrong.any():
        raise FormatError(
            path,
            f"{SAMPLES}/split",
            f"sample {start + int(np.argmax(wrong))} split {int(split[np.argmax(wrong)])}"
            f" for category {int(category[np.argmax(wrong)])}",
            "split 3 exactly on the held-out category",
        )
    expected = (start + np.arange(len(split))) // layout.variants_per_grasp
    if not np.array_equal(values["grasp_index"], expected):
        bad = int(np.argmax(values["grasp_index"] != expected))
        raise FormatError(
            path,
            f"{SAMPLES}/grasp_index",
            f"sample {start + bad} has grasp {int(values['grasp_index'][bad])}",
            f"{int(expected[bad])} (sample // variants_per_grasp)",
        )
    counts += np.bincount(split, minlength=len(SPLITS))[: len(SPLITS)]
