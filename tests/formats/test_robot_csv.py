"""Tests of formats/robot_csv.py: round trip, the hand-written fixture, and one test per rejected fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formats.errors import FormatError
from formats.robot_csv import RobotLog, read_robot_csv, write_robot_csv

FIXTURES = Path(__file__).parent / "fixtures"
HEADER = (
    "time_s,q.a,q.b,target_ee.x,target_ee.y,target_ee.z,target_ee.rx,target_ee.ry,target_ee.rz,target_hand.h"
)


def row(t: str, q_b: str = "0.2") -> str:
    return f"{t},0.1,{q_b},0.3,0.4,0.5,0.0,0.1,0.2,0.9"


def make_log(rng: np.random.Generator, n: int = 50) -> RobotLog:
    return RobotLog(
        t_s=np.cumsum(rng.uniform(0.001, 0.1, n)) + 1e4 / 3,
        joint_names=("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3", "extra"),
        joint_positions=rng.normal(size=(n, 7)),
        target_ee=rng.normal(size=(n, 6)),
        hand_joint_names=tuple(f"j{i}" for i in range(16)),
        hand_targets=rng.normal(size=(n, 16)) * 1e-7,
    )


def fault(tmp_path: Path, text: str, **kwargs: tuple[str, ...]) -> str:
    path = tmp_path / "log.csv"
    path.write_text(text)
    with pytest.raises(FormatError) as error:
        read_robot_csv(path, **kwargs)
    return str(error.value)


def test_round_trip_is_bit_exact(tmp_path: Path) -> None:
    log = make_log(np.random.default_rng(0))
    write_robot_csv(tmp_path / "log.csv", log)
    back = read_robot_csv(tmp_path / "log.csv", log.joint_names, log.hand_joint_names)
    assert back.joint_names == log.joint_names and back.hand_joint_names == log.hand_joint_names
    for field in ("t_s", "joint_positions", "target_ee", "hand_targets"):
        assert getattr(back, field).tobytes() == getattr(log, field).tobytes(), field
    assert not list(tmp_path.glob(".*tmp*"))


def test_reads_hand_written_fixture() -> None:
    log = read_robot_csv(FIXTURES / "robot_3steps.csv")
    assert log.joint_names == ("shoulder_pan", "elbow")
    assert log.hand_joint_names == ("index_mcp", "thumb_cmc")
    assert (
        log.joint_positions.shape == (3, 2)
        and log.target_ee.shape == (3, 6)
        and log.hand_targets.shape == (3, 2)
    )
    assert log.t_s[1] == 12.533333333
    assert log.target_ee[0, 4] == np.pi
    assert log.joint_positions.dtype == np.float64


def test_rejects_empty_file(tmp_path: Path) -> None:
    assert fault(tmp_path, "") == "log.csv: file is empty, expected a header and at least one row"


def test_rejects_header_without_rows(tmp_path: Path) -> None:
    assert (
        fault(tmp_path, HEADER + "\n")
        == "log.csv: line 2: no data rows, expected at least one row after the header"
    )


def test_rejects_truncated_last_line(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("0.0"), row("0.1"), "0.2,0.1,0.2"])
    assert (
        fault(tmp_path, text)
        == "log.csv: line 4: 3 fields (file truncated in its last line), expected 10 fields as in the header"
    )


def test_rejects_wrong_header(tmp_path: Path) -> None:
    text = "\n".join([HEADER.replace("time_s", "time"), row("0.0")])
    assert (
        fault(tmp_path, text)
        == 'log.csv: line 1, column 1: header starts with "time", expected "time_s" (a robot CSV header)'
    )


def test_rejects_missing_column(tmp_path: Path) -> None:
    text = "\n".join([HEADER.replace("target_ee.rz,", ""), "0.0,0.1,0.2,0.3,0.4,0.5,0.0,0.1,0.9"])
    assert (
        fault(tmp_path, text) == 'log.csv: line 1, column 9: found "target_hand.h", expected "target_ee.rz"'
    )


def test_rejects_unknown_column(tmp_path: Path) -> None:
    text = "\n".join([HEADER + ",gripper", row("0.0") + ",1"])
    assert (
        fault(tmp_path, text)
        == 'log.csv: line 1, column 11: found "gripper", expected a "target_hand.<joint>" column'
    )


def test_rejects_unexpected_joint_names(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("0.0")])
    message = fault(tmp_path, text, expected_joint_names=("a", "c"))
    assert message == 'log.csv: line 1, column 3 "q.b": joint "b", expected "q.c"'


def test_rejects_missing_hand_joint(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("0.0")])
    message = fault(tmp_path, text, expected_hand_joint_names=("h", "i"))
    assert message == 'log.csv: line 1, column 11: missing joint column, expected "target_hand.i"'


def test_rejects_time_going_back(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("0.0"), row("0.2"), row("0.1")])
    assert fault(tmp_path, text) == 'log.csv: line 4, "time_s": 0.1 after 0.2, expected increasing time'


def test_rejects_duplicated_time(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("0.0"), row("0.1"), row("0.1")])
    assert fault(tmp_path, text) == 'log.csv: line 4, "time_s": 0.1 after 0.1, expected increasing time'


@pytest.mark.parametrize("cell", ["nan", "-inf"])
def test_rejects_non_finite(tmp_path: Path, cell: str) -> None:
    text = "\n".join([HEADER, row("0.0"), row("0.1", q_b=cell)])
    assert fault(tmp_path, text) == f'log.csv: line 3, "q.b": {cell}, expected a finite number'


def test_rejects_text_cell(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("0.0", q_b="abc")])
    assert fault(tmp_path, text) == 'log.csv: line 2, "q.b": "abc" is not a number, expected a number'


def test_rejects_empty_cell(tmp_path: Path) -> None:
    text = "\n".join([HEADER, row("0.0", q_b="")])
    assert fault(tmp_path, text) == 'log.csv: line 2, "q.b": empty cell, expected a number'


def test_writer_rejects_wrong_shape(tmp_path: Path) -> None:
    log = make_log(np.random.default_rng(1), n=3)
    bad = RobotLog(
        log.t_s,
        log.joint_names,
        log.joint_positions[:, :2],
        log.target_ee,
        log.hand_joint_names,
        log.hand_targets,
    )
    with pytest.raises(FormatError) as error:
        write_robot_csv(tmp_path / "out.csv", bad)
    assert str(error.value) == "out.csv: joint_positions: shape (3, 2), expected (3, 7)"
    assert not (tmp_path / "out.csv").exists()


def test_writer_rejects_time_going_back(tmp_path: Path) -> None:
    log = make_log(np.random.default_rng(2), n=3)
    bad = RobotLog(
        log.t_s[::-1].copy(),
        log.joint_names,
        log.joint_positions,
        log.target_ee,
        log.hand_joint_names,
        log.hand_targets,
    )
    with pytest.raises(FormatError) as error:
        write_robot_csv(tmp_path / "out.csv", bad)
    assert str(error.value).startswith('out.csv: step 1, "time_s": ')
    assert str(error.value).endswith(", expected increasing time")
