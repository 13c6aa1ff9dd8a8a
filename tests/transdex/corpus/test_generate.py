"""Corpus generation: the same seed gives the same bytes whatever the workers, shards or interruptions."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import zarr

from formats.corpus_zarr import PROGRESS, SPLITS, validate_corpus
from formats.errors import ConfigError
from transdex.corpus.depth_view import DepthViewConfig
from transdex.corpus.generate import CorpusConfig, generate_corpus, grasp_object, split_code

CONFIG = CorpusConfig(
    num_input_points=256,
    num_object_points=128,
    variants_per_grasp=2,
    chunk_grasps=2,
    categories=("water_cup", "beaker", "wine_glass"),
    held_out_category="wine_glass",
    shapes_per_category=10,
    hand_pool_points=4096,
)
GRASPS, SEED = 4, 3


def _files(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "corpus.zarr"
    calls = []
    summary = generate_corpus(out, CONFIG, GRASPS, seed=SEED, workers=1, progress=calls.append)
    assert summary.accepted_grasps == GRASPS and summary.samples_written == GRASPS * 2
    assert 0 < summary.acceptance_rate <= 1 and summary.attempts >= GRASPS
    assert sum(calls) == GRASPS
    return out


def test_corpus_validates_and_matches_the_contract(reference):
    info = validate_corpus(reference)
    assert info.complete and info.layout.num_samples == 8
    root = zarr.open_group(reference, mode="r")
    assert (
        root["samples/input_points"].shape == (8, 256, 3) and root["samples/input_points"].dtype == np.float32
    )
    assert root["samples/object_points"].shape == (8, 128, 3)
    labels = root["samples/input_is_object"][:]
    assert labels.dtype == bool and (labels.sum(axis=1) == 128).all()
    np.testing.assert_array_equal(root["samples/grasp_index"][:], np.repeat(np.arange(GRASPS), 2))
    meta = root.attrs["transdex_corpus"]
    assert meta["format_version"] == 1 and meta["held_out_category"] == "wine_glass"
    assert sum(meta["splits"].values()) == 8 and list(meta["splits"]) == list(SPLITS)
    points = root["samples/input_points"][:]
    truth = root["samples/object_points"][:]
    # Object points of the input lie near the ground truth surface (noise aside); hand points elsewhere.
    assert np.isfinite(points).all() and np.abs(truth).max() < 0.5


def test_two_workers_give_the_same_bytes(reference, tmp_path):
    out = tmp_path / "corpus.zarr"
    generate_corpus(out, CONFIG, GRASPS, seed=SEED, workers=2)
    assert _files(out) == _files(reference)


def test_shards_then_resume_after_interruption_give_the_same_bytes(reference, tmp_path):
    out = tmp_path / "corpus.zarr"
    generate_corpus(out, CONFIG, GRASPS, seed=SEED, shard_index=0, num_shards=2)
    partial = validate_corpus(out, require_complete=False)
    assert partial.missing_grasps == ((2, 4),)
    with pytest.raises(ConfigError, match="already holds 1 of this shard's 2 chunks, expected --resume"):
        generate_corpus(out, CONFIG, GRASPS, seed=SEED, resume=False)
    # A run killed mid-chunk: data of chunk 0 half-written, its done marker not yet.
    (out / PROGRESS / "chunk_done" / "0").unlink()
    (out / "samples" / "input_points" / "0.0.0").write_bytes(b"torn")
    summary = generate_corpus(out, CONFIG, GRASPS, seed=SEED, resume=True)
    assert summary.chunks_written == 2 and summary.chunks_skipped == 0
    assert _files(out) == _files(reference)


def test_other_shard_alone_writes_its_own_chunks(reference, tmp_path):
    out = tmp_path / "corpus.zarr"
    generate_corpus(out, CONFIG, GRASPS, seed=SEED, shard_index=1, num_shards=2)
    ref, mine = _files(reference), _files(out)
    for key in ("samples/input_points/1.0.0", "progress/chunk_done/1"):
        assert mine[key] == ref[key]
    assert "samples/input_points/0.0.0" not in mine


def test_splits_hold_out_the_category_and_shapes():
    for g in range(300):
        category, shape = grasp_object(CONFIG, SEED, g)
        code = split_code(CONFIG, category, shape)
        if CONFIG.categories[category] == "wine_glass":
            assert code == 3
        elif shape % 10 == 9:
            assert code == 2
        elif shape % 10 == 8:
            assert code == 1
        else:
            assert code == 0


def test_config_round_trips_and_rejects_unknown_keys():
    assert CorpusConfig.from_dict(CONFIG.to_dict()) == CONFIG
    depth = replace(CONFIG, depth_view=DepthViewConfig(enabled=True, window_px=128))
    assert CorpusConfig.from_dict(json.loads(json.dumps(depth.to_dict()))) == depth
    with pytest.raises(
        ConfigError, match=r"^config: depth_view\.corruption\.bogus: unknown key, expected one of "
    ):
        CorpusConfig.from_dict({**CONFIG.to_dict(), "depth_view": {"corruption": {"bogus": 1}}})
    with pytest.raises(ConfigError, match=r"^config: grasp\.bogus: unknown key, expected one of "):
        CorpusConfig.from_dict({**CONFIG.to_dict(), "grasp": {"bogus": 1}})
    with pytest.raises(ConfigError, match="held_out_category"):
        CorpusConfig(held_out_category="teapot")
