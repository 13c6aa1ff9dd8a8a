"""The robot log CSV: arm joint positions, end-effector targets and hand joint targets over time.

Our own format (docs/formats/devices.md). One header line, then one row per control step::

    time_s,q.<joint>...,target_ee.x,target_ee.y,target_ee.z,target_ee.rx,target_ee.ry,target_ee.rz,target_hand.<joint>...

Floats are written with Python's shortest round-trip ``repr``, so a write-then-read gives back the same float64
bits. Times are seconds on the robot controller's clock.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from formats.atomic import write_text_atomic
from formats.errors import FormatError
from formats.timeseries import (
    cell_table,
    check_finite,
    check_increasing,
    csv_line_locator,
    parse_floats,
    read_csv_rows,
)

logger = logging.getLogger(__name__)

TIME_COLUMN = "time_s"
JOINT_PREFIX = "q."
HAND_PREFIX = "target_hand."
TARGET_EE_COLUMNS = tuple(f"target_ee.{axis}" for axis in ("x", "y", "z", "rx", "ry", "rz"))


@dataclass(frozen=True)
class RobotLog:
    """One robot recording; row i of every array is control step i."""

    t_s: npt.NDArray[np.float64]  # (N,) s, robot controller clock, strictly increasing
    joint_names: tuple[str, ...]  # J arm joint names, column order
    joint_positions: npt.NDArray[np.float64]  # (N, J) rad, measured
    target_ee: npt.NDArray[
        np.float64
    ]  # (N, 6) commanded end-effector pose in the robot base frame: x, y, z in m, rotation vector in rad
    hand_joint_names: tuple[str, ...]  # H hand joint names, column order
    hand_targets: npt.NDArray[np.float64]  # (N, H) rad, commanded hand joint positions


def header_columns(joint_names: Sequence[str], hand_joint_names: Sequence[str]) -> tuple[str, ...]:
    """The header of a robot CSV with these joints, in file order."""
    return (
        (TIME_COLUMN,)
        + tuple(JOINT_PREFIX + name for name in joint_names)
        + TARGET_EE_COLUMNS
        + tuple(HAND_PREFIX + name for name in hand_joint_names)
    )


def write_robot_csv(path: str | Path, log: RobotLog) -> None:
    """Write ``log`` to ``path`` (temporary file, then rename), after checking its shapes and values."""
    path = Path(path)
    columns = header_columns(log.joint_names, log.hand_joint_names)
    table = log_table(path, log)
    lines = [",".join(columns)]
    lines.extend(",".join(map(repr, row)) for row in table.tolist())
    write_text_atomic(path, "\n".join(lines) + "\n")
    logger.info("wrote %d robot steps to %s", len(table), path)


def read_robot_csv(
    path: str | Path,
    expected_joint_names: Sequence[str] | None = None,
    expected_hand_joint_names: Sequence[str] | None = None,
) -> RobotLog:
    """Read a robot CSV, checking its header (and joint names, when expected ones are given), values and time order."""
    path = Path(path)
    rows = read_csv_rows(path)
    header = rows[0]
    joint_names, hand_joint_names = _parse_header(path, header)
    _check_names(path, header, JOINT_PREFIX, joint_names, expected_joint_names, first_column=1)
    first_hand = 1 + len(joint_names) + len(TARGET_EE_COLUMNS)
    _check_names(
        path, header, HAND_PREFIX, hand_joint_names, expected_hand_joint_names, first_column=first_hand
    )

    locate = csv_line_locator(2)
    values, _ = parse_floats(path, cell_table(path, rows[1:], 2, len(header)), header, locate)
    check_finite(path, values, header, locate)
    check_increasing(path, values[:, 0], TIME_COLUMN, locate)
    j = len(joint_names)
    return RobotLog(
        t_s=values[:, 0].copy(),
        joint_names=joint_names,
        joint_positions=values[:, 1 : 1 + j].copy(),
        target_ee=values[:, 1 + j : first_hand].copy(),
        hand_joint_names=hand_joint_names,
        hand_targets=values[:, first_hand:].copy(),
    )


def _parse_header(path: Path, header: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Split the header into arm and hand joint names, rejecting the first column out of place."""
    if not header or header[0] != TIME_COLUMN:
        found = header[0] if header else ""
        raise FormatError(
            path, "line 1, column 1", f'header starts with "{found}"', f'"{TIME_COLUMN}" (a robot CSV header)'
        )
    i = 1
    while i < len(header) and header[i].startswith(JOINT_PREFIX):
        i += 1
    joint_names = tuple(name[len(JOINT_PREFIX) :] for name in header[1:i])
    for expected in TARGET_EE_COLUMNS:
        found = header[i] if i < len(header) else None
        if found != expected:
            problem = "missing column" if found is None else f'found "{found}"'
            raise FormatError(path, f"line 1, column {i + 1}", problem, f'"{expected}"')
        i += 1
    for k in range(i, len(header)):
        if not header[k].startswith(HAND_PREFIX):
            raise FormatError(
                path, f"line 1, column {k + 1}", f'found "{header[k]}"', f'a "{HAND_PREFIX}<joint>" column'
            )
    hand_joint_names = tuple(name[len(HAND_PREFIX) :] for name in header[i:])
    for names, prefix, start in ((joint_names, JOINT_PREFIX, 1), (hand_joint_names, HAND_PREFIX, i)):
        seen: set[str] = set()
        for k, name in enumerate(names):
            if not name or name in seen:
                raise FormatError(
                    path,
                    f'line 1, column {start + k + 1} "{prefix}{name}"',
                    "empty or repeated joint name",
                    "unique joint names",
                )
            seen.add(name)
    return joint_names, hand_joint_names


def _check_names(
    path: Path,
    header: Sequence[str],
    prefix: str,
    found: tuple[str, ...],
    expected: Sequence[str] | None,
    first_column: int,
) -> None:
    """Compare joint names with the ones the caller expects, naming the first column that differs."""
    if expected is None or tuple(expected) == found:
        return
    for k in range(max(len(found), len(expected))):
        have = found[k] if k < len(found) else None
        want = expected[k] if k < len(expected) else None
        if have != want:
            column = first_column + k + 1
            where = (
                f'line 1, column {column} "{prefix}{have}"'
                if have is not None
                else f"line 1, column {column}"
            )
            problem = f'joint "{have}"' if have is not None else "missing joint column"
            wanted = f'"{prefix}{want}"' if want is not None else f"no more {prefix}<joint> columns"
            raise FormatError(path, where, problem, wanted)


def log_table(path: Path, log: RobotLog) -> npt.NDArray[np.float64]:
    """Check the log as the reader would, then lay it out as the (N, 1 + J + 6 + H) table of the file."""
    n = len(log.t_s)
    expected_shapes = {
        "t_s": (n,),
        "joint_positions": (n, len(log.joint_names)),
        "target_ee": (n, len(TARGET_EE_COLUMNS)),
        "hand_targets": (n, len(log.hand_joint_names)),
    }
    for field, shape in expected_shapes.items():
        found = np.shape(getattr(log, field))
        if found != shape:
            raise FormatError(path, field, f"shape {found}", f"{shape}")
    if n == 0:
        raise FormatError(path, "t_s", "no steps", "at least one step")
    table = np.column_stack([log.t_s, log.joint_positions, log.target_ee, log.hand_targets]).astype(
        np.float64
    )
    columns = header_columns(log.joint_names, log.hand_joint_names)
    for column in columns:
        if any(char in column for char in ',"\r\n'):
            raise FormatError(
                path, f'column "{column}"', "name holds a comma, quote or newline", "a plain joint name"
            )
    _parse_header(path, columns)
    check_finite(path, table, columns, _step)
    check_increasing(path, table[:, 0], TIME_COLUMN, _step)
    return table


def _step(row: int) -> str:
    return f"step {row}"
