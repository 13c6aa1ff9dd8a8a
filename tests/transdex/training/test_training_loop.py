"""Tests of transdex/training/{loop,corpus_dataset,pretrain}.py.

The corpus comes from ``factories.write_toy_corpus`` (spheres and cylinders held by a few "hand"
points, written by the corpus format's own writer).
"""

from __future__ import annotations

import dataclasses
import json
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
import zarr
from factories import tiny_pretrain_config, write_toy_corpus

from formats.errors import ConfigError, FormatError
from transdex.config import config_to_dict
from transdex.models.reconstruction import ReconstructionEncoder
from transdex.training.corpus_dataset import Corpus, PretrainBatches
from transdex.training.loop import OptimConfig, cosine_lr
from transdex.training.metrics import read_metrics
from transdex.training.pretrain import export_encoder, train_pretrain
from transdex.training.sampler import batch_positions, rows_at


@pytest.fixture
def corpus(tmp_path: Path) -> Path:
    return write_toy_corpus(tmp_path / "corpus.zarr")


# ---------------------------------------------------------------- schedule, data order


def test_cosine_schedule_warms_up_then_decays_to_the_floor():
    optim = OptimConfig(lr=1.0, warmup_steps=4, min_lr_ratio=0.1)
    lrs = [cosine_lr(s, 20, optim) for s in range(21)]
    assert lrs[:4] == [0.25, 0.5, 0.75, 1.0]
    assert all(a >= b for a, b in zip(lrs[4:], lrs[5:])) and lrs[20] == pytest.approx(0.1)


def test_data_order_covers_each_epoch_once_and_splits_ranks(corpus):
    rows = Corpus.open(corpus).indices("train")
    positions = np.concatenate([batch_positions(s, 3, r, 2) for s in range(2) for r in range(2)])
    assert positions.tolist() == list(range(12))
    epoch0 = rows_at(np.arange(len(rows)), rows, seed=1)
    assert sorted(epoch0.tolist()) == rows.tolist()
    np.testing.assert_array_equal(rows_at(np.arange(len(rows)), rows, seed=1), epoch0)


def test_corpus_reader_rejects_a_wrong_version_and_a_wrong_dtype(tmp_path):
    path = write_toy_corpus(tmp_path / "c.zarr", num_samples=4)
    root = zarr.open_group(path, mode="a")
    root.attrs["transdex_corpus"] = {**root.attrs["transdex_corpus"], "format_version": 2}
    with pytest.raises(
        FormatError, match=r"^c\.zarr: attrs\.transdex_corpus\.format_version: 2, expected 1$"
    ):
        Corpus.open(path)
    root.attrs["transdex_corpus"] = {**root.attrs["transdex_corpus"], "format_version": 1}
    root["samples"].create_array("split", shape=(4,), dtype=np.int32, overwrite=True)
    with pytest.raises(FormatError, match=r"^c\.zarr: samples/split: dtype int32, expected uint8$"):
        Corpus.open(path)


def test_batches_are_normalised_and_pure_functions_of_the_step(corpus):
    config = tiny_pretrain_config()
    batches = PretrainBatches(Corpus.open(corpus), config.data, batch_size=4, seed=3)
    a, b = batches.batch(2), batches.batch(2)
    assert (
        torch.equal(a.points, b.points)
        and torch.equal(a.queries, b.queries)
        and torch.equal(a.labels, b.labels)
    )
    assert a.points.shape == (4, 128, 3) and a.queries.shape == (4, 128, 3)
    radius = a.points.norm(dim=-1)
    torch.testing.assert_close(radius.amax(dim=1), torch.ones(4))
    torch.testing.assert_close(a.points.mean(dim=1), torch.zeros(4, 3), atol=1e-5, rtol=0)
    assert not torch.equal(a.points, batches.batch(3).points)


# ---------------------------------------------------------------- the loop


def test_resume_continues_the_same_loss_curve_bit_for_bit(corpus, tmp_path):
    straight = train_pretrain(tiny_pretrain_config(), corpus, tmp_path / "straight")
    train_pretrain(tiny_pretrain_config(), corpus, tmp_path / "split", max_steps=3)
    resumed = train_pretrain(None, corpus, tmp_path / "split", resume=True)
    assert resumed.start_step == 3 and resumed.step == 6
    losses = [
        [r["loss"] for r in read_metrics(run / "metrics.jsonl")]
        for run in (tmp_path / "straight", tmp_path / "split")
    ]
    assert len(losses[0]) == 6 and losses[0] == losses[1]
    assert straight.weights_sha256 == resumed.weights_sha256
    assert (tmp_path / "split" / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "split" / "config.json").read_text()) == config_to_dict(
        tiny_pretrain_config()
    )
    # The exported encoder loads alone and encodes a raw (unnormalised) cloud.
    encoder = ReconstructionEncoder.load(export_encoder(tmp_path / "split"))
    assert encoder.encode(torch.rand(2, 128, 3)).cls.shape == (2, 32)
    with pytest.raises(ConfigError, match="differs"):
        train_pretrain(
            dataclasses.replace(tiny_pretrain_config(), optim=OptimConfig(lr=0.5)),
            corpus,
            tmp_path / "split",
            resume=True,
        )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, port: int, corpus: str, out: str) -> None:
    import os

    torch.set_num_threads(1)
    os.environ.update(
        RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE="2", MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port)
    )
    summary = train_pretrain(tiny_pretrain_config(total_steps=2), corpus, Path(out) / "run")
    (Path(out) / f"rank{rank}.txt").write_text(summary.weights_sha256)


def test_two_gloo_processes_end_with_identical_weights(corpus, tmp_path):
    mp.spawn(_ddp_worker, args=(_free_port(), str(corpus), str(tmp_path)), nprocs=2, join=True)
    digests = [(tmp_path / f"rank{r}.txt").read_text() for r in range(2)]
    assert digests[0] == digests[1]
    records = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert [r["step"] for r in records] == [1, 2] and records[-1]["samples_per_s"] > 0
    # Two ranks of 4 samples took a different path from one process of 4: the weights differ from a solo run.
    solo = train_pretrain(tiny_pretrain_config(total_steps=2), corpus, tmp_path / "solo")
    assert solo.weights_sha256 != digests[0]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_training_runs_on_cuda(corpus, tmp_path):
    summary = train_pretrain(tiny_pretrain_config(total_steps=2), corpus, tmp_path / "gpu", device="cuda")
    assert summary.step == 2 and np.isfinite(summary.last_metrics["loss"])
