"""The Manus Core ergonomics CSV: 20 finger joint angles per glove frame, in degrees.

Columns ``Frame, Elapsed_Time_In_Milliseconds, Time`` and the 20 channels of ``MANUS_CHANNELS``. The reader
accepts them in any order and ignores extra columns, but every one of them must be there. Times are the glove
host's clock: ``t_s`` is the elapsed milliseconds over 1000, ``Time`` is kept as the text Manus wrote.
"""

from __future__ import annotations

import csv
import io
import logging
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
    parse_ints,
    read_csv_rows,
    require_columns,
)

logger = logging.getLogger(__name__)

FRAME_COLUMN = "Frame"
ELAPSED_MS_COLUMN = "Elapsed_Time_In_Milliseconds"
TIME_OF_DAY_COLUMN = "Time"
MANUS_CHANNELS: tuple[str, ...] = (
    "Thumb_CMC_Spread",
    "Thumb_CMC_Flex",
    "Thumb_PIP_Flex",
    "Thumb_DIP_Flex",
) + tuple(
    f"{finger}_{joint}"
    for finger in ("Index", "Middle", "Ring", "Pinky")
    for joint in ("MCP_Spread", "MCP_Flex", "PIP_Flex", "DIP_Flex")
)
COLUMNS = (FRAME_COLUMN, ELAPSED_MS_COLUMN, TIME_OF_DAY_COLUMN) + MANUS_CHANNELS


@dataclass(frozen=True)
class GloveLog:
    """One glove recording; row i of every array is glove frame i."""

    frame: npt.NDArray[np.int64]  # (N,) Manus frame counter
    t_s: npt.NDArray[np.float64]  # (N,) s, Elapsed_Time_In_Milliseconds / 1000, glove host clock
    time_of_day: tuple[str, ...]  # N wall-clock strings as Manus wrote them ("Time" column), not parsed
    channels: tuple[str, ...]  # the 20 names of MANUS_CHANNELS, column order of values_deg
    values_deg: npt.NDArray[np.float64]  # (N, 20) joint angles in degrees


def write_manus_csv(path: str | Path, log: GloveLog) -> None:
    """Write ``log`` in Manus' column order with CRLF lines, as Manus Core does (temporary file, then rename)."""
    path = Path(path)
    n = len(log.t_s)
    if log.channels != MANUS_CHANNELS:
        raise FormatError(path, "channels", f"{log.channels}", "MANUS_CHANNELS in order")
    for field, shape in {"frame": (n,), "time_of_day": (n,), "values_deg": (n, len(MANUS_CHANNELS))}.items():
        if np.shape(getattr(log, field)) != shape:
            raise FormatError(path, field, f"shape {np.shape(getattr(log, field))}", f"{shape}")
    elapsed_ms = np.asarray(log.t_s, dtype=np.float64) * 1000.0
    check_finite(
        path, np.column_stack([elapsed_ms, log.values_deg]), (ELAPSED_MS_COLUMN,) + MANUS_CHANNELS, _frame
    )
    check_increasing(path, elapsed_ms, ELAPSED_MS_COLUMN, _frame)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\r\n")
    writer.writerow(COLUMNS)
    for frame, ms, clock, values in zip(
        log.frame.tolist(), elapsed_ms.tolist(), log.time_of_day, log.values_deg.tolist(), strict=True
    ):
        writer.writerow([frame, repr(ms), clock, *map(repr, values)])
    write_text_atomic(path, text.getvalue())
    logger.info("wrote %d glove frames to %s", n, path)


def read_manus_csv(path: str | Path) -> GloveLog:
    """Read a Manus ergonomics CSV, checking columns, numbers and time order."""
    path = Path(path)
    rows = read_csv_rows(path)
    header = [name.strip() for name in rows[0]]
    index = require_columns(
        path,
        header,
        COLUMNS,
        "line 1",
        "Frame, Elapsed_Time_In_Milliseconds, Time and the 20 Manus ergonomics channels",
    )
    cells = cell_table(path, rows[1:], 2, len(header))
    locate = csv_line_locator(2)
    frame = parse_ints(path, cells[:, index[FRAME_COLUMN]], FRAME_COLUMN, locate)
    numeric = (ELAPSED_MS_COLUMN,) + MANUS_CHANNELS
    values, _ = parse_floats(path, cells[:, [index[name] for name in numeric]], numeric, locate)
    check_finite(path, values, numeric, locate)
    check_increasing(path, values[:, 0], ELAPSED_MS_COLUMN, locate)
    return GloveLog(
        frame=frame,
        t_s=values[:, 0] / 1000.0,
        time_of_day=tuple(cells[:, index[TIME_OF_DAY_COLUMN]].tolist()),
        channels=MANUS_CHANNELS,
        values_deg=values[:, 1:].copy(),
    )


def _frame(row: int) -> str:
    return f"frame {row}"
