"""`transdex train` and `transdex eval`: exit codes, one JSON object, one-line errors, help with examples."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from factories import rrd_verify, strict_json, tiny_pretrain_config, write_toy_corpus
from typer.testing import CliRunner

from transdex.config import save_config
from transdex_cli.app import app

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize(
    "command", [["train", "pretrain"], ["train", "policy"], ["eval", "recon"], ["eval", "policy"]]
)
def test_every_command_has_help_with_an_example(command: list[str]):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0 and "Examples" in result.output


def test_train_then_eval_policy_json(hold_dataset: Path, tmp_path: Path):
    run = tmp_path / "run"
    result = runner.invoke(
        app,
        [
            "train",
            "policy",
            "--dataset",
            str(hold_dataset),
            "--policy",
            "dp3",
            "--preset",
            "tiny",
            "--out",
            str(run),
            "--max-steps",
            "2",
            "--set",
            "loop.log_every=1",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)  # exactly one JSON object
    assert summary["policy"] == "dp3" and summary["step"] == 2 and Path(summary["policy_path"]).is_file()
    assert json.loads((run / "config.json").read_text())["loop"]["log_every"] == 1

    result = runner.invoke(
        app,
        [
            "eval",
            "policy",
            "--checkpoint",
            str(run / "policy.pt"),
            "--dataset",
            str(hold_dataset),
            "--split",
            "val",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["split"] == "val" and len(report["overall"]["arm_position_mm_per_step"]) == 4
    assert Path(report["report_path"]).is_file()
    assert report["precision"] == "fp32" and report["against_fp32"] is None

    eval_int8 = ["eval", "policy", "--checkpoint", str(run / "policy.pt"), "--dataset", str(hold_dataset)]
    result = runner.invoke(app, [*eval_int8, "--precision", "int8", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    deviation = report["against_fp32"]
    assert report["precision"] == "int8" and set(deviation) == {
        f"{metric}_{stat}"
        for metric in ("arm_position_mm", "arm_rotation_deg", "hand_joint_deg")
        for stat in ("mean", "max")
    }
    assert 0 < deviation["hand_joint_deg_mean"] <= deviation["hand_joint_deg_max"]
    result = runner.invoke(app, [*eval_int8, "--precision", "int8", "--sim", "pour", "--server", "h:1"])
    assert result.exit_code == 2 and "--precision" in result.output

    result = runner.invoke(
        app,
        [
            "train",
            "policy",
            "--dataset",
            str(hold_dataset),
            "--out",
            str(run),
            "--resume",
            "--max-steps",
            "3",
        ],
    )
    assert result.exit_code == 0 and result.stdout.startswith("trained dp3: step 3/20")


def test_bad_inputs_are_one_line_exit_1_and_usage_errors_exit_2(hold_dataset: Path, tmp_path: Path):
    (tmp_path / "empty").mkdir()
    result = runner.invoke(
        app,
        [
            "train",
            "policy",
            "--dataset",
            str(tmp_path / "empty"),
            "--policy",
            "dp3",
            "--preset",
            "tiny",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: empty: ")
    result = runner.invoke(
        app,
        [
            "train",
            "policy",
            "--dataset",
            str(hold_dataset),
            "--policy",
            "transdex",
            "--preset",
            "tiny",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    assert result.exit_code == 1 and result.output.strip().startswith(
        "error: config: pretrained_encoder: missing"
    )
    result = runner.invoke(
        app,
        [
            "train",
            "policy",
            "--dataset",
            str(tmp_path / "nowhere"),
            "--policy",
            "dp3",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    assert result.exit_code == 2  # Typer's check that the path exists
    result = runner.invoke(
        app, ["eval", "policy", "--checkpoint", str(hold_dataset / ".zattrs"), "--dataset", str(hold_dataset)]
    )
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and "not a TransDex checkpoint" in lines[0]


def test_eval_policy_sim_runs_closed_loop_reproducibly(hold_dataset: Path, tmp_path: Path):
    run = tmp_path / "run"
    result = runner.invoke(
        app,
        [
            "train",
            "policy",
            "--dataset",
            str(hold_dataset),
            "--policy",
            "dp3",
            "--preset",
            "tiny",
            "--out",
            str(run),
            "--max-steps",
            "2",
        ],
    )
    assert result.exit_code == 0, result.output
    reports = []
    for out in ("a", "b"):
        result = runner.invoke(
            app,
            [
                "eval",
                "policy",
                "--checkpoint",
                str(run / "policy.pt"),
                "--sim",
                "shake",
                "--episodes",
                "1",
                "--seed",
                "7",
                "--time-limit",
                "1.0",
                "--out",
                str(tmp_path / out),
                "--json",
            ],
        )
        assert result.exit_code == 0, result.output
        reports.append(json.loads(result.stdout))
    report = reports[0]
    assert report["task"] == "shake" and report["setting"] == "seen" and len(report["episodes"]) == 1
    assert report["extra"]["time_limit"] == 1.0
    episode = report["episodes"][0]
    assert episode["seed"] == 7 and episode["reason"] in (
        "never_grasped",
        "dropped",
        "too_small",
        "not_shaken",
        "shaken",
    )
    assert 0.0 <= report["success_ci95"][0] <= report["success_rate"] <= report["success_ci95"][1] <= 1.0
    # The same seed gives the same report bytes (but for the folder it names); the rollout is a valid recording.
    first, second = ((tmp_path / out / "report.json").read_text() for out in ("a", "b"))
    assert first.replace(str(tmp_path / "a"), str(tmp_path / "b")) == second
    assert rrd_verify(Path(episode["rrd"])).returncode == 0
    assert (
        (tmp_path / "a" / "report.md").read_text().startswith("# Closed-loop evaluation: dp3 on shake (seen)")
    )

    # ACT's temporal ensemble: a chunk every frame, the report beside the plain one and saying so.
    ensemble = ["eval", "policy", "--checkpoint", str(run / "policy.pt"), "--sim", "shake", "--episodes", "1"]
    ensemble += ["--seed", "7", "--time-limit", "1.0", "--rrd-episodes", "0", "--temporal-ensemble", "0.01"]
    result = runner.invoke(app, [*ensemble, "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["json_path"] == str(run / "closed_loop" / "shake-seen-ensemble" / "report.json")
    assert report["extra"]["temporal_ensemble"] == 0.01 and report["extra"]["action_steps"] == 1
    assert report["episodes"][0]["chunks"] > episode["chunks"]
    result = runner.invoke(app, [*ensemble, "--ensemble-arm-only", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["json_path"].endswith("shake-seen-ensemble-arm/report.json")
    assert report["extra"]["ensemble_arm_only"] is True
    result = runner.invoke(app, [*ensemble, "--ensemble-hand", "0.2", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["json_path"].endswith("shake-seen-ensemble-hand/report.json")
    assert report["extra"]["ensemble_hand"] == 0.2 and report["extra"]["temporal_ensemble"] == 0.01
    result = runner.invoke(app, [*ensemble[:-2], "--ensemble-arm-only"])
    assert result.exit_code == 2 and "--ensemble-arm-only" in result.output
    result = runner.invoke(app, [*ensemble[:-2], "--ensemble-hand", "0"])
    assert result.exit_code == 2 and "--ensemble-hand" in result.output
    result = runner.invoke(app, [*ensemble, "--ensemble-arm-only", "--ensemble-hand", "0.2"])
    assert result.exit_code == 2 and "--ensemble-hand" in result.output
    result = runner.invoke(app, [*ensemble, "--action-steps", "4"])
    assert (
        result.exit_code == 2 and "--temporal-ensemble" in result.output and "Traceback" not in result.output
    )

    result = runner.invoke(app, ["eval", "policy", "--checkpoint", str(run / "policy.pt"), "--sim", "stir"])
    assert (
        result.exit_code == 2
        and "Invalid value for '--sim': Value error, 'stir' is not one of" in result.output
    )
    result = runner.invoke(app, ["eval", "policy", "--checkpoint", str(run / "policy.pt")])
    assert result.exit_code == 2 and "Invalid value for --dataset: required without --sim" in result.output


def test_train_pretrain_json_and_eval_recon_bad_checkpoint(tmp_path: Path):
    corpus = write_toy_corpus(tmp_path / "corpus.zarr")
    save_config(tiny_pretrain_config(total_steps=4), tmp_path / "tiny.json")
    result = runner.invoke(
        app,
        [
            "train",
            "pretrain",
            "--corpus",
            str(corpus),
            "--out",
            str(tmp_path / "pre"),
            "--config",
            str(tmp_path / "tiny.json"),
            "--max-steps",
            "2",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["step"] == 2 and Path(summary["encoder_path"]).is_file()
    result = runner.invoke(
        app, ["eval", "recon", "--checkpoint", str(tmp_path / "pre" / "encoder.pt"), "--corpus", str(corpus)]
    )
    assert result.exit_code == 1 and result.output.strip().startswith("error: encoder.pt: kind:")
    result = runner.invoke(
        app,
        [
            "eval",
            "recon",
            "--checkpoint",
            str(tmp_path / "pre" / "checkpoint.pt"),
            "--corpus",
            str(corpus),
            "--max-samples",
            "4",
            "--no-sweep",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "samples" in json.dumps(
        strict_json(result.stdout)
    )  # RFC 8259: an empty reconstruction's CD is null
    result = runner.invoke(
        app,
        [
            "viz",
            "recon",
            "--checkpoint",
            str(tmp_path / "pre" / "checkpoint.pt"),
            "--corpus",
            str(corpus),
            "--index",
            "0",
            "--index",
            "1",
            "--out",
            str(tmp_path / "r.rrd"),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "CD-L2" in result.stdout and "{" not in result.stdout and result.stdout.strip().endswith("r.rrd")
