"""The corpus zarr: write-then-read, zarr reads it back, and one exact one-line message per fault."""

import json
from pathlib import Path

import numpy as np
import pytest
import zarr

from formats.corpus_zarr import (
    CORPUS_ATTR,
    META_KEYS,
    CorpusLayout,
    create_corpus,
    done_chunks,
    read_meta,
    validate_corpus,
    write_chunk,
)
from formats.errors import FormatError

LAYOUT = CorpusLayout(
    num_grasps=3, variants_per_grasp=2, chunk_grasps=2, num_input_points=8, num_object_points=4
)


def _meta(**changes):
    meta = {
        "format_version": 1,
        "categories": ["cup", "vase"],
        "held_out_category": "vase",
        "num_samples": 6,
        "num_grasps": 3,
        "variants_per_grasp": 2,
        "chunk_grasps": 2,
        "num_input_points": 8,
        "num_object_points": 4,
        "seed": 0,
        "config": {"a": 1},
        "splits": {"train": 4, "val": 0, "test_unseen_shapes": 0, "test_unseen_category": 2},
    }
    meta.update(changes)
    return meta


def _chunk(chunk: int) -> dict[str, np.ndarray]:
    grasps = LAYOUT.chunk_grasp_range(chunk)
    rows = len(grasps) * 2
    labels = np.zeros((rows, 8), bool)
    labels[:, :4] = True
    category = np.array([1 if g == 2 else 0 for g in grasps for _ in range(2)], np.int16)
    return {
        "input_points": np.full((rows, 8, 3), 0.1 * chunk, np.float32),
        "input_is_object": labels,
        "object_points": np.zeros((rows, 4, 3), np.float32),
        "category": category,
        "shape_index": np.zeros(rows, np.int32),
        "split": np.where(category == 1, 3, 0).astype(np.uint8),
        "grasp_index": np.repeat(np.array(list(grasps), np.int64), 2),
    }


@pytest.fixture
def corpus(tmp_path: Path) -> Path:
    path = tmp_path / "corpus.zarr"
    assert create_corpus(path, LAYOUT, _meta())
    for chunk in range(LAYOUT.num_chunks):
        write_chunk(path, LAYOUT, chunk, _chunk(chunk))
    return path


def test_round_trip_and_zarr_reads_it(corpus):
    info = validate_corpus(corpus)
    assert info.complete and info.chunks_done == 2 and info.splits["test_unseen_category"] == 2
    root = zarr.open_group(corpus, mode="r", zarr_format=2)
    assert root["samples/input_points"].chunks == (4, 8, 3)
    np.testing.assert_array_equal(root["samples/input_points"][4:], np.full((2, 8, 3), 0.1, np.float32))
    assert read_meta(corpus)["categories"] == ["cup", "vase"]
    assert json.loads((corpus / ".zattrs").read_text())[CORPUS_ATTR]["format_version"] == 1


def test_joining_needs_the_same_metadata(corpus):
    assert create_corpus(corpus, LAYOUT, _meta()) is False
    with pytest.raises(FormatError) as error:
        create_corpus(corpus, LAYOUT, _meta(seed=1))
    assert str(error.value) == (
        "corpus.zarr: attrs.transdex_corpus.seed: 0 differs from this run's, "
        "expected the same seed, grasp count and config to continue a corpus"
    )


def test_missing_chunks_are_reported(tmp_path):
    path = tmp_path / "corpus.zarr"
    create_corpus(path, LAYOUT, _meta())
    write_chunk(path, LAYOUT, 0, _chunk(0))
    assert done_chunks(path, LAYOUT).tolist() == [True, False]
    with pytest.raises(FormatError) as error:
        validate_corpus(path)
    assert str(error.value) == (
        "corpus.zarr: progress/chunk_done: 1 of 2 chunks not written (first missing grasps "
        "2-2), expected every chunk written (continue with --resume)"
    )
    assert validate_corpus(path, require_complete=False).missing_grasps == ((2, 3),)


def _rewrite(path: Path, name: str, value) -> None:
    zarr.open_array(path / "samples" / name, mode="r+", zarr_format=2)[:] = value


@pytest.mark.parametrize(
    "fault, message",
    [
        ("truncated", "corpus.zarr: samples/object_points: missing, expected a float32 array"),
        ("nan", "corpus.zarr: samples/input_points: sample 1 is not finite, expected finite coordinates"),
        (
            "labels",
            "corpus.zarr: samples/input_is_object: sample 0 has points of one kind only, "
            "expected hand and object points in every sample",
        ),
        (
            "split",
            "corpus.zarr: samples/split: sample 0 split 3 for category 0, expected split 3 exactly on the "
            "held-out category",
        ),
        (
            "grasp",
            "corpus.zarr: samples/grasp_index: sample 1 has grasp 1, expected 0 (sample // variants_per_grasp)",
        ),
        ("version", "corpus.zarr: attrs.transdex_corpus.format_version: 2, expected 1"),
        (
            "count",
            "corpus.zarr: attrs.transdex_corpus.num_samples: 7, expected 6 (num_grasps x variants_per_grasp)",
        ),
        ("not_zarr", "corpus.zarr: not a zarr v2 group, expected a corpus.zarr folder"),
    ],
)
def test_each_fault_has_its_one_line_message(corpus, fault, message):
    root = zarr.open_group(corpus, mode="r+", zarr_format=2)
    if fault == "truncated":
        import shutil

        shutil.rmtree(corpus / "samples" / "object_points")
    elif fault == "nan":
        points = root["samples/input_points"][:]
        points[1, 3, 0] = np.nan
        _rewrite(corpus, "input_points", points)
    elif fault == "labels":
        _rewrite(corpus, "input_is_object", np.ones((6, 8), bool))
    elif fault == "split":
        _rewrite(corpus, "split", np.full(6, 3, np.uint8))
    elif fault == "grasp":
        _rewrite(corpus, "grasp_index", np.arange(6, dtype=np.int64))
    elif fault in ("version", "count"):
        meta = read_meta(corpus)
        meta.update({"format_version": 2} if fault == "version" else {"num_samples": 7})
        root.attrs[CORPUS_ATTR] = meta
    elif fault == "not_zarr":
        (corpus / ".zgroup").unlink()
    with pytest.raises(FormatError) as error:
        validate_corpus(corpus)
    assert str(error.value) == message
    assert "\n" not in str(error.value)


def test_meta_keys_are_all_required(tmp_path):
    with pytest.raises(ValueError, match="lacks"):
        create_corpus(tmp_path / "c.zarr", LAYOUT, {k: 0 for k in META_KEYS[:-1]})
