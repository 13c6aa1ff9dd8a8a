"""The recorder writes sessions that our own readers accept, deterministically."""

from __future__ import annotations

import hashlib
from pathlib import Path

from factories import record_hold_session

from transdex.inspection import inspect_session


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_session_is_valid_and_has_every_stream(hold_session: Path):
    report = inspect_session(hold_session)
    names = {s.name for s in report.streams}
    assert names == {"robot", "glove", "mocap", "tactile", "camera/wrist", "camera/table"}
    rates = {s.name: s.rate_hz for s in report.streams}
    assert abs(rates["robot"] - 100) < 3 and abs(rates["tactile"] - 30) < 2 and abs(rates["camera/table"] - 10) < 1
    assert report.facts["success"] is True


def test_same_seed_same_bytes(tmp_path: Path, small_rig: Path, hold_session: Path):
    again = record_hold_session(tmp_path / "again", small_rig)
    assert _digest(again) == _digest(hold_session)


def test_other_seed_other_session(tmp_path: Path, small_rig: Path, hold_session: Path):
    other = record_hold_session(tmp_path / "other", small_rig, seed=1)
    assert _digest(other)["robot.csv"] != _digest(hold_session)["robot.csv"]
