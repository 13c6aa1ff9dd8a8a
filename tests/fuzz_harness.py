"""Damaged copies of every file a session, a dataset, a corpus and a checkpoint hold, and the property each
command must keep on them; shared by tests/formats/test_fuzz.py and benchmarks/fuzz.py (a longer run).

The property: the command exits non-zero with one line on stderr and no traceback, or succeeds (any
stderr line then is a warning); either way it leaves no partial output.
"""

from __future__ import annotations

import re
import shutil
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hypothesis import strategies as st
from typer.testing import CliRunner

from transdex_cli.app import app

# A session recorded with every camera, robot and tactile stream as a rosbag2 folder, per storage: the
# folder the rosbag2 targets name (build_ros2_sessions writes them). A rosbag2 folder names its storage
# file after itself: cameras/table/table.mcap.
ROS2_SESSIONS = {"mcap": "session-ros2-mcap", "sqlite3": "session-ros2-sqlite3"}
ROS2_STREAMS = (
    ("RealSense rosbag2", "cameras/table"),
    ("robot rosbag2", "robot"),
    ("tactile rosbag2", "tactile"),
)
STORAGE_SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3"}
HUGE_NUMBERS = (b"1e999", b"-1e999", b"9" * 400, b"18446744073709551617", b"nan")
DAMAGE_KINDS = ("truncate", "flip", "zero", "non_utf8", "nul", "huge", "empty", "folder")


@dataclass(frozen=True)
class Damage:
    """One way to damage a file: ``kind`` at ``where`` (a fraction of its length), ``amount`` bits/bytes/choice."""

    kind: str
    where: float
    amount: int

    def apply(self, file: Path) -> None:
        data = file.read_bytes()
        at = min(int(self.where * len(data)), max(len(data) - 1, 0))
        if self.kind == "folder":
            file.unlink()
            file.mkdir()
            return
        if self.kind == "empty":
            damaged = b""
        elif self.kind == "truncate":
            damaged = data[:at]
        elif self.kind == "flip":
            damaged = bytearray(data)
            damaged[at] ^= 1 << (self.amount % 8)
        elif self.kind == "zero":
            damaged = data[:at] + bytes(min(self.amount, len(data) - at)) + data[at + self.amount :]
        elif self.kind == "non_utf8":
            damaged = data[:at] + b"\xff\xfe\xc3" + data[at:]
        elif self.kind == "nul":
            damaged = data[:at] + b"\x00" + data[at:]
        else:  # huge: the number at or after ``at`` (else the last one) becomes one no float64 or int64 holds
            numbers = list(re.finditer(rb"-?\d+(\.\d+)?(e-?\d+)?", data))
            after = [m for m in numbers if m.end() > at] or numbers[-1:]
            if not after:
                damaged = data + HUGE_NUMBERS[0]
            else:
                m = after[0]
                damaged = data[: m.start()] + HUGE_NUMBERS[self.amount % len(HUGE_NUMBERS)] + data[m.end() :]
        file.write_bytes(bytes(damaged))


damages = st.builds(
    Damage, st.sampled_from(DAMAGE_KINDS), st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 64)
)


@dataclass(frozen=True)
class Target:
    """A file type: the fixture folder it lives in, its path there, and the command that reads it.

    ``command(copy, out)`` gets the damaged copy of the fixture folder and an empty output folder.
    """

    name: str
    folder: str
    member: str
    command: Callable[[Path, Path], list[str]]


def _convert(copy: Path, out: Path) -> list[str]:
    return ["convert", str(copy), "--zarr", str(out / "d.zarr")]


def _inspect(copy: Path, out: Path) -> list[str]:
    return ["inspect", str(copy)]


def _viz_episode(copy: Path, out: Path) -> list[str]:
    return ["viz", "episode", str(copy), "--out", str(out / "e.rrd")]


def targets(corpus: Path) -> list[Target]:
    """Every file type, each with the command a user would run on it first. ``corpus``: an undamaged
    corpus for the checkpoint commands."""

    def recon(member: str) -> Callable[[Path, Path], list[str]]:
        return lambda copy, out: [
            "eval",
            "recon",
            "--checkpoint",
            str(copy / member),
            "--corpus",
            str(corpus),
            "--max-samples",
            "1",
            "--no-sweep",
            "--json",
        ]

    session = [
        ("session manifest (JSON)", "session.json"),
        ("rig profile (YAML)", "rig.yaml"),
        ("robot CSV", "robot.csv"),
        ("Manus CSV", "glove.csv"),
        ("Motive CSV", "mocap.csv"),
        ("tactile log", "tactile.tactile"),
        ("RealSense bag", "cameras/table.bag"),
    ]
    ros2 = [
        (f"{name} {part} ({storage})", folder, f"{bag}/{file}")
        for storage, folder in ROS2_SESSIONS.items()
        for name, bag in ROS2_STREAMS
        for part, file in (
            ("storage", Path(bag).name + STORAGE_SUFFIX[storage]),
            ("metadata (YAML)", "metadata.yaml"),
        )
    ]
    return [
        *(Target(name, "session", member, _convert) for name, member in session),
        *(Target(name, folder, member, _convert) for name, folder, member in ros2),
        Target("dataset attributes (zarr JSON)", "dataset.zarr", ".zattrs", _inspect),
        Target("dataset array metadata (zarr JSON)", "dataset.zarr", "data/state/.zarray", _inspect),
        Target("dataset episode ends (zarr JSON)", "dataset.zarr", "meta/episode_ends/.zarray", _inspect),
        Target("dataset frames (blosc chunk)", "dataset.zarr", "data/state/0.0", _viz_episode),
        Target("corpus attributes (zarr JSON)", "corpus.zarr", ".zattrs", _inspect),
        Target("corpus samples (blosc chunk)", "corpus.zarr", "samples/input_points/0.0.0", _inspect),
        Target("pre-training checkpoint (torch zip)", "run", "checkpoint.pt", recon("checkpoint.pt")),
    ]


_runner = CliRunner()


def build_ros2_sessions(root: Path, rig: Path) -> None:
    """The rosbag2 targets' sessions under ``root``: short recordings (0.5 s) whose camera bags and robot and
    tactile streams are rosbag2 folders, one session per storage."""
    from factories import record_hold_session

    for storage, folder in ROS2_SESSIONS.items():
        record_hold_session(
            root / folder,
            rig,
            seconds=0.5,
            bag_format="ros2",
            robot_tactile_format="ros2",
            ros2_storage=storage,
        )


def check(target: Target, fixtures: Path, damage: Damage, work: Path) -> str:
    """Damage a copy of ``target``'s file, run its command, assert the property; return the outcome
    ("rejected" or "accepted") for the benchmark's table."""
    copy = work / target.folder
    shutil.copytree(fixtures / target.folder, copy)
    out = work / "out"
    out.mkdir()
    damage.apply(copy / target.member)
    before = _tree(copy)
    result = _runner.invoke(app, target.command(copy, out))
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise AssertionError(
            f"{target.name}, {damage}: {''.join(traceback.format_exception(result.exception))}"
        )
    stderr = [line for line in result.stderr.splitlines() if line.strip()]
    assert "Traceback" not in result.output, (target.name, damage, result.output)
    if result.exit_code == 2 and damage.kind == "folder":
        # The option itself names a file: click rejects the folder before any reader runs.
        assert "is a directory" in result.stderr, (target.name, damage, result.stderr)
        return "rejected"
    if result.exit_code != 0:
        assert len(stderr) == 1 and stderr[0].startswith(("error:", "failed")), (target.name, damage, stderr)
        assert not any(out.iterdir()), (target.name, damage, "partial output", sorted(out.iterdir()))
        assert _tree(copy) == before, (target.name, damage, "a failed command changed its input folder")
        return "rejected"
    assert all(line.startswith("WARNING") for line in stderr), (target.name, damage, stderr)
    return "accepted"


def _tree(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))
