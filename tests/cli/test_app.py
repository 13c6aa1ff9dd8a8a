"""The CLI: commands listed, exit codes, one-line errors, JSON output."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from factories import strict_json
from typer.testing import CliRunner

from transdex import __version__
from transdex_cli.app import app

runner = CliRunner()


def test_help_lists_the_commands():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("convert", "gen-pretrain", "viz", "train", "eval", "sim", "inspect", "check", "rig"):
        assert command in result.output


def test_the_cli_starts_without_torch_or_pybullet():
    """Every choice (--policy, --setting, ...) is built from transdex.names and the light registries: --help stays
    about a second."""
    code = "import sys, transdex_cli.app; print(sorted(m for m in ('torch', 'pybullet') if m in sys.modules))"
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).parents[2],
    )
    assert result.stdout.strip() == "[]"


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"transdex {__version__}"


@pytest.mark.parametrize(
    "command",
    [
        ["convert"],
        ["inspect"],
        ["check"],
        ["gen-pretrain"],
        ["sim", "record"],
        ["sim", "experts"],
        ["rig", "show"],
        ["rig", "urdf"],
        ["train", "pretrain"],
        ["train", "policy"],
        ["eval", "recon"],
        ["eval", "policy"],
        ["viz", "session"],
        ["viz", "episode"],
        ["viz", "recon"],
    ],
)
def test_every_command_has_help_with_an_example(command: list[str]):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0 and "Examples" in result.output


def test_inspect_bad_input_is_one_line_exit_1(tmp_path: Path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "session.json").write_text("{}")
    result = runner.invoke(app, ["inspect", str(tmp_path / "s")])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert (
        len(lines) == 1 and lines[0].startswith("error: session.json: ") and "Traceback" not in result.output
    )


def test_inspect_session_json(hold_session: Path):
    result = runner.invoke(app, ["inspect", str(hold_session), "--json"])
    assert result.exit_code == 0
    report = json.loads(result.output)
    assert report["kind"] == "session" and {s["name"] for s in report["streams"]} >= {"robot", "tactile"}


def test_convert_json_and_failure_exit_code(tmp_path: Path, hold_session: Path):
    bad = tmp_path / "bad"
    shutil.copytree(hold_session, bad)
    (bad / "tactile.tactile").write_bytes(b"")
    result = runner.invoke(
        app, ["convert", str(hold_session), str(bad), "--zarr", str(tmp_path / "d.zarr"), "--json"]
    )
    assert result.exit_code == 1, "a failed session makes the exit code say so"
    summary = json.loads(result.output)
    assert summary["converted"] == 1 and summary["failed"] == 1 and summary["frames"] > 0
    again = runner.invoke(
        app, ["convert", str(hold_session), "--zarr", str(tmp_path / "d.zarr"), "--append", "--json"]
    )
    assert again.exit_code == 0 and json.loads(again.output)["skipped"] == 1


def test_viz_session_writes_a_verified_rrd(tmp_path: Path, hold_session: Path):
    import subprocess
    import sys

    out = tmp_path / "session.rrd"
    result = runner.invoke(app, ["viz", "session", str(hold_session), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["rrd"] == str(out)
    rerun = Path(sys.executable).with_name("rerun")
    assert (
        subprocess.run([str(rerun), "rrd", "verify", str(out)], capture_output=True, timeout=120).returncode
        == 0
    )


def test_viz_recon_needs_one_input(tmp_path: Path):
    checkpoint = tmp_path / "checkpoint.pt"
    checkpoint.write_bytes(b"x")
    result = runner.invoke(
        app, ["viz", "recon", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "r.rrd")]
    )
    assert (
        result.exit_code == 2 and "Invalid value for --corpus: give exactly one of --corpus" in result.output
    )


@pytest.mark.parametrize(
    "args,option,choices",
    [
        (["sim", "experts", "--task", "stir"], "--task", "'pour', 'shake', 'rotate'"),
        (
            ["convert", ".", "--zarr", "d.zarr", "--task", "stir"],
            "--task",
            "'pour', 'shake', 'rotate', 'unknown'",
        ),
        (
            ["eval", "recon", "--checkpoint", "pyproject.toml", "--corpus", ".", "--split", "unseen"],
            "--split",
            "'train', 'val', 'test_unseen_shapes', 'test_unseen_category', 'test'",
        ),
        (
            ["eval", "policy", "--checkpoint", "pyproject.toml", "--split", "test"],
            "--split",
            "'val', 'train', 'all'",
        ),
        (
            ["eval", "policy", "--checkpoint", "pyproject.toml", "--sim", "pour", "--setting", "dark"],
            "--setting",
            "'seen', 'unseen_objects', 'strong_depth'",
        ),
        (
            ["train", "policy", "--dataset", ".", "--out", "run", "--policy", "dp4"],
            "--policy",
            "'transdex', 'transdex_no_pretrain', 'transdex_no_tactile', 'transdex_no_diff_pred', 'dp3', 'vitac3d', "
            "'tacdex3d_p', 'privileged'",
        ),
    ],
)
def test_a_value_outside_the_registry_is_a_usage_error(args: list[str], option: str, choices: str):
    result = runner.invoke(app, args)
    assert result.exit_code == 2 and f"Invalid value for '{option}'" in result.output
    assert choices in " ".join(
        line.strip("│ ") for line in result.output.splitlines()
    )  # the panel may wrap it


def test_json_output_writes_null_for_undefined_numbers(capsys):
    from transdex_cli.common import print_json

    print_json(
        {"overall": {"cd_l2": float("nan"), "num_empty": 3}, "rates": [1.5, float("inf")], "pair": (1, 2)}
    )
    assert strict_json(capsys.readouterr().out) == {
        "overall": {"cd_l2": None, "num_empty": 3},
        "rates": [1.5, None],
        "pair": [1, 2],
    }


@pytest.mark.parametrize(
    "args",
    [
        ["inspect", "{session}", "--json"],
        ["inspect", "{dataset}", "--json"],
        ["rig", "show", "--json"],
        ["convert", "{session}", "--zarr", "{tmp}/d.zarr", "--json"],
    ],
)
def test_every_json_output_parses_strictly(
    args: list[str], hold_session: Path, hold_dataset: Path, tmp_path: Path
):
    result = runner.invoke(
        app, [a.format(session=hold_session, dataset=hold_dataset, tmp=tmp_path) for a in args]
    )
    assert result.exit_code == 0, result.output
    assert isinstance(strict_json(result.stdout), dict)


def test_eval_recon_given_the_encoder_says_to_pass_the_checkpoint(tmp_path: Path):
    from factories import tiny_encoder, write_toy_corpus

    encoder, corpus = tiny_encoder(tmp_path / "encoder.pt"), write_toy_corpus(tmp_path / "corpus.zarr")
    for command in (
        ["eval", "recon", "--corpus", str(corpus)],
        ["viz", "recon", "--corpus", str(corpus), "--out", str(tmp_path / "r.rrd")],
    ):
        result = runner.invoke(app, [*command, "--checkpoint", str(encoder)])
        assert result.exit_code == 1
        assert result.stderr.strip() == (
            "error: encoder.pt: kind: 'reconstruction_encoder', expected 'pretrain_run' "
            "(this is the exported encoder; pass the run's checkpoint.pt, which also "
            "holds the decoder)"
        )
        assert not (tmp_path / "r.rrd").exists()


def test_inspect_records_a_motive_take_shorter_than_its_header(tmp_path: Path, hold_session: Path):
    session = Path(shutil.copytree(hold_session, tmp_path / "s"))
    lines = (session / "mocap.csv").read_bytes().split(b"\r\n")
    (session / "mocap.csv").write_bytes(b"\r\n".join(lines[:-3]) + b"\r\n")  # the last two frame lines lost
    result = runner.invoke(app, ["inspect", str(session), "--json"])
    assert result.exit_code == 0, result.output
    mocap = next(s for s in json.loads(result.stdout)["streams"] if s["name"] == "mocap")
    frames = mocap["frames"]
    assert mocap["warnings"] == [
        f'mocap.csv: line 1, "Total Exported Frames": {frames + 2} but the file has '
        f"{frames} frame lines; read the {frames}"
    ]


@pytest.mark.parametrize(
    "task,reason", [("pour", "never_grasped"), ("shake", "never_grasped"), ("rotate", "timeout")]
)
def test_a_recording_shorter_than_the_experts_phases_is_judged(
    task: str, reason: str, tmp_path: Path, small_rig: Path
):
    """2 s is before pour's and shake's grasps and cuts rotate's strokes short: the session is written and
    judged on what happened, never a traceback."""
    result = runner.invoke(
        app,
        [
            "sim",
            "record",
            "--task",
            task,
            "--seconds",
            "2",
            "--out",
            str(tmp_path / "s"),
            "--rig",
            str(small_rig),
            "--camera-rate",
            "5",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = strict_json(result.stdout)
    assert (summary["success"], summary["reason"]) == (False, reason) and summary["sim_seconds"] == 2.0
    assert (tmp_path / "s" / "session.json").is_file()


def test_sim_experts_json():
    result = runner.invoke(app, ["sim", "experts", "--task", "rotate", "--seeds", "1", "--json"])
    assert result.exit_code == 0, result.output
    report = strict_json(result.stdout)
    assert (report["seeds"], report["successes"], report["outcomes"][0]["reason"]) == (1, 1, "rotated")
