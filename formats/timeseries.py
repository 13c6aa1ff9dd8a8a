"""Checks every time-series reader in ``formats/`` shares, each raising the first fault as a one-line FormatError.

A reader turns its bytes into arrays, then calls these checks with a ``locate`` function that maps a row index
to where that row lives in the file (``"line 9"`` for a CSV, ``"record 3 at byte 4120"`` for a binary log), so
every message names the file and the place.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from formats.decoding import decode_utf8, decoding
from formats.errors import FormatError

Locate = Callable[[int], str]
QUATERNION_NORM_TOLERANCE = 1e-3  # float32 quaternions written by a ROS node are unit to about 1e-7
INT64_MIN, INT64_MAX = int(np.iinfo(np.int64).min), int(np.iinfo(np.int64).max)


def csv_line_locator(first_data_line: int) -> Locate:
    """Return ``locate`` for CSV rows whose row 0 sits on 1-based line ``first_data_line``."""
    return lambda row: f"line {first_data_line + row}"


def read_nonempty_bytes(path: Path) -> bytes:
    """Read the whole file, rejecting an empty one."""
    with decoding(path, "a readable file"):
        data = path.read_bytes()
    if not data:
        raise FormatError(path, None, "file is empty", "a header and at least one row")
    return data


def read_csv_rows(path: Path) -> list[list[str]]:
    """Read a UTF-8 CSV (LF or CRLF, optional BOM) as one list of cells per line; row i is line i + 1."""
    text = decode_utf8(path, read_nonempty_bytes(path), "UTF-8 text")
    lines = text.splitlines()
    reader = csv.reader(lines)
    rows = []
    for row in reader:
        rows.append(row)
        if reader.line_num != len(rows):
            # A quoted cell swallowed the next line: report where the quote opened.
            raise FormatError(path, f"line {len(rows)}", "unbalanced quote", "each row on one line")
    return rows


def cell_table(
    path: Path, rows: Sequence[list[str]], first_line: int, n_fields: int
) -> npt.NDArray[np.object_]:
    """Stack data rows into an (N, n_fields) object array of cell strings, rejecting rows of another width.

    ``first_line`` is the 1-based line of ``rows[0]``. A short last row is reported as a truncated file.
    """
    if not rows:
        raise FormatError(path, f"line {first_line}", "no data rows", "at least one row after the header")
    for i, row in enumerate(rows):
        if len(row) != n_fields:
            last = i == len(rows) - 1
            problem = f"{len(row)} fields" + (
                " (file truncated in its last line)" if last and len(row) < n_fields else ""
            )
            raise FormatError(path, f"line {first_line + i}", problem, f"{n_fields} fields as in the header")
    # An object array of the str cells: numpy casts it with float() per cell, twice as fast as from a <U array.
    return np.array(rows, dtype=object).reshape(len(rows), n_fields)


def parse_floats(
    path: Path,
    cells: npt.NDArray[np.object_],
    names: Sequence[str],
    locate: Locate,
    blank_is_nan: bool = False,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Parse (N, C) cell strings (object array) to float64; return the values and the mask of blank cells.

    Blank cells become NaN when ``blank_is_nan`` (Motive's occlusion), else they are rejected. Parsing is one
    vectorised numpy cast; only on failure is the first bad cell searched for, to name it.
    """
    blank = cells == ""
    if blank.any() and not blank_is_nan:
        row, col = _first_true(blank)
        raise FormatError(path, _where(locate, row, names[col]), "empty cell", "a number")
    filled = np.where(blank, "nan", cells)
    try:
        values = filled.astype(np.float64)
    except ValueError:
        for (row, col), text in np.ndenumerate(filled):
            try:
                float(text)
            except ValueError:
                raise FormatError(
                    path, _where(locate, row, names[col]), f'"{text}" is not a number', "a number"
                ) from None
        raise
    return values, blank


def parse_ints(
    path: Path, cells: npt.NDArray[np.object_], name: str, locate: Locate
) -> npt.NDArray[np.int64]:
    """Parse an (N,) column of cell strings as int64, naming the first cell that is not an integer."""
    try:
        return cells.astype(np.int64)
    except (ValueError, TypeError, OverflowError):
        for row, text in enumerate(cells):
            try:
                value = int(text)
            except ValueError:
                raise FormatError(
                    path, _where(locate, row, name), f'"{text}" is not an integer', "an integer"
                ) from None
            if not INT64_MIN <= value <= INT64_MAX:
                raise FormatError(
                    path,
                    _where(locate, row, name),
                    f"{len(str(abs(value)))}-digit integer",
                    "an int64 integer",
                ) from None
        raise


def check_finite(
    path: Path,
    values: npt.NDArray[np.floating],
    names: Sequence[str],
    locate: Locate,
    allowed_nan: npt.NDArray[np.bool_] | None = None,
) -> None:
    """Reject NaN and inf in (N, C) ``values``, except NaN where ``allowed_nan`` is set (a format's blanks)."""
    bad = ~np.isfinite(values)
    if allowed_nan is not None:
        bad &= ~(allowed_nan & np.isnan(values))
    if bad.any():
        row, col = _first_true(bad.reshape(len(values), -1))
        value = float(values.reshape(len(values), -1)[row, col])
        raise FormatError(path, _where(locate, row, names[col]), f"{value!r}", "a finite number")


def check_increasing(path: Path, values: npt.NDArray, name: str, locate: Locate, what: str = "time") -> None:
    """Reject the first value of the (N,) series that repeats or goes back from the one before it."""
    if len(values) < 2:
        return
    bad = np.flatnonzero(np.diff(values) <= 0)
    if bad.size:
        row = int(bad[0]) + 1
        now, before = values[row].item(), values[row - 1].item()
        raise FormatError(path, _where(locate, row, name), f"{now!r} after {before!r}", f"increasing {what}")


def check_unit_quaternions(path: Path, quats: npt.NDArray[np.float64], locate: Locate) -> None:
    """Reject the first of the (N, 4) quaternions whose norm is off 1 by more than the tolerance."""
    norms = np.linalg.norm(quats, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUATERNION_NORM_TOLERANCE)
    if bad.size:
        raise FormatError(
            path,
            locate(int(bad[0])),
            f"quaternion norm {norms[bad[0]]:.6g}",
            f"1 within {QUATERNION_NORM_TOLERANCE:g}",
        )


def require_columns(
    path: Path, header: Sequence[str], required: Sequence[str], where: str, expected: str
) -> dict[str, int]:
    """Map each required column name to its index in ``header``; reject a duplicated or missing one.

    ``expected`` says in a few words which columns a file of this format has.
    """
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        if name in index:
            raise FormatError(
                path, f'{where}, column {i + 1} "{name}"', "duplicate column", "each column once"
            )
        index[name] = i
    for name in required:
        if name not in index:
            raise FormatError(path, where, f'missing column "{name}"', expected)
    return {name: index[name] for name in required}


def require_choice(
    path: Path, field: str, value: str, choices: Mapping[str, object] | Sequence[str], what: str
) -> None:
    """Reject a header value (version, units, rotation type, ...) that is not one of ``choices``."""
    if value not in choices:
        raise FormatError(
            path, field, f'{what} "{value}" is not supported', f"one of {_listing(list(choices))}"
        )


def _first_true(mask: npt.NDArray[np.bool_]) -> tuple[int, int]:
    row = int(np.flatnonzero(mask.any(axis=1))[0])
    return row, int(np.flatnonzero(mask[row])[0])


def _where(locate: Locate, row: int, name: str) -> str:
    return f'{locate(row)}, "{name}"'


def _listing(names: Sequence[str]) -> str:
    return ", ".join(f'"{n}"' for n in names)
