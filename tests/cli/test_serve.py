"""`transdex serve` as a process: the closed loop through it gives the in-process report byte for byte, SIGTERM
drains and exits 0 with one JSON summary, and bad inputs are one line."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from factories import preset_policy
from typer.testing import CliRunner

from transdex_cli.app import app

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("one_thread")


def test_serve_has_help_with_an_example():
    result = runner.invoke(app, ["serve", "--help"])
    assert result.exit_code == 0 and "Examples" in result.output


def test_the_closed_loop_through_the_server_writes_the_in_process_report(hold_dataset: Path, tmp_path: Path):
    policy = preset_policy(tmp_path / "policy.pt", hold_dataset)
    command = [str(Path(sys.executable).parent / "transdex"), "serve", "--policy", str(policy), "--port", "0"]
    server = subprocess.Popen(
        [*command, "--dataset", str(hold_dataset), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ | {"OMP_NUM_THREADS": "1"},
    )
    try:
        evaluate = [
            "eval",
            "policy",
            "--checkpoint",
            str(policy),
            "--dataset",
            str(hold_dataset),
            "--sim",
            "shake",
            "--episodes",
            "1",
            "--seed",
            "7",
            "--time-limit",
            "1.0",
            "--rrd-episodes",
            "0",
            "--out",
            str(tmp_path / "closed_loop"),
            "--json",
        ]
        result = runner.invoke(app, evaluate)  # in-process, while the server starts
        assert result.exit_code == 0, result.output
        in_process = (tmp_path / "closed_loop" / "report.json").read_bytes()

        lines = iter(server.stderr.readline, "")  # pybullet may print its build time first
        port = next(filter(None, (re.search(r"serving dp3 on 127\.0\.0\.1:(\d+)", line) for line in lines)))
        result = runner.invoke(app, [*evaluate, "--server", f"127.0.0.1:{port[1]}"])
        assert result.exit_code == 0, result.output
        assert (tmp_path / "closed_loop" / "report.json").read_bytes() == in_process
        assert json.loads(result.stdout)["episodes"][0]["chunks"] > 1
    finally:
        server.send_signal(signal.SIGTERM)
        out, err = server.communicate(timeout=30)
    assert server.returncode == 0, err
    summary = json.loads(out)  # one JSON object
    assert summary["frames"] > 1 and summary["dropped"] == 0 and set(summary["calls"]) == {"OK"}
    assert "Traceback" not in err


def test_bad_inputs_are_one_line(hold_dataset: Path, tmp_path: Path):
    result = runner.invoke(app, ["serve", "--policy", str(hold_dataset / ".zattrs")])
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and "not a TransDex checkpoint" in lines[0]

    policy = preset_policy(tmp_path / "policy.pt", hold_dataset)
    evaluate = ["eval", "policy", "--checkpoint", str(policy), "--dataset", str(hold_dataset)]
    result = runner.invoke(app, [*evaluate, "--sim", "shake", "--server", "127.0.0.1:1"])
    lines = result.output.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and "127.0.0.1:1: UNAVAILABLE: " in lines[0]
    result = runner.invoke(app, [*evaluate, "--server", "127.0.0.1:1"])
    assert result.exit_code == 2 and "Invalid value for --server: only with --sim" in result.output
