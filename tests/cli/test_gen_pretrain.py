"""`transdex gen-pretrain` writes a corpus that `transdex inspect` validates."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from transdex_cli.app import app

runner = CliRunner()


def test_gen_pretrain_then_inspect(tmp_path: Path):
    corpus = tmp_path / "corpus.zarr"
    result = runner.invoke(
        app,
        ["gen-pretrain", "--out", str(corpus), "--num-grasps", "2", "--variants-per-grasp", "2", "--json"],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["accepted_grasps"] == 2 and summary["samples_written"] == 4
    report = json.loads(runner.invoke(app, ["inspect", str(corpus), "--json"]).output)
    assert report["kind"] == "corpus" and report["facts"]["samples"] == 4


def test_existing_shard_needs_resume(tmp_path: Path):
    corpus = tmp_path / "corpus.zarr"
    args = ["gen-pretrain", "--out", str(corpus), "--num-grasps", "1", "--variants-per-grasp", "1"]
    assert runner.invoke(app, args).exit_code == 0
    again = runner.invoke(app, args)
    assert again.exit_code == 1 and "expected --resume to continue it" in again.output
    assert runner.invoke(app, [*args, "--resume"]).exit_code == 0


def test_depth_view_corpus_validates(tmp_path: Path):
    corpus = tmp_path / "corpus.zarr"
    args = [
        "gen-pretrain",
        "--out",
        str(corpus),
        "--num-grasps",
        "1",
        "--variants-per-grasp",
        "2",
        "--depth-view",
        "--json",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["samples_written"] == 2
    assert json.loads(runner.invoke(app, ["inspect", str(corpus), "--json"]).output)["facts"]["samples"] == 2
