"""OptiTrack Motive CSV exports (formats 1.21 to 1.24): rigid-body poses and marker positions per frame.

Layout (CRLF lines): line 1 holds key/value pairs (format version, take name, rates, units, ...), line 2 is blank,
lines 3-6 label each column with its asset type, name, ID and quantity (Rotation, Position, Error Per Marker,
Mean Marker Error, Marker Quality), line 7 names the axis (X, Y, Z, W or empty), data from line 8. 1.21 leaves
the row labels (Type, Name, ID) empty and calls the time column ``Time``; later formats say ``Time (Seconds)``;
1.24 may add a ``TimeCode`` column, which is skipped. An empty cell is an occluded value and reads as NaN.
Lengths are converted from ``Length Units`` to meters. Times are seconds on Motive's capture clock.
"""

from __future__ import annotations

import csv
import io
import logging
import math
from dataclasses import dataclass, field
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
    require_choice,
)

logger = logging.getLogger(__name__)

SUPPORTED_VERSIONS = ("1.21", "1.22", "1.23", "1.24")
WRITTEN_VERSION = "1.23"
METERS_PER_UNIT = {"Meters": 1.0, "Centimeters": 0.01, "Millimeters": 0.001}
ROTATION_TYPE = "Quaternion"  # the only one read: Euler orders would each need their own convention
REQUIRED_KEYS = (
    "Format Version",
    "Take Name",
    "Capture Frame Rate",
    "Export Frame Rate",
    "Capture Start Time",
    "Total Frames in Take",
    "Rotation Type",
    "Length Units",
)
TIME_COLUMNS = ("Time (Seconds)", "Time")
LEADING_COLUMNS = ("Frame",) + TIME_COLUMNS + ("TimeCode",)
RIGID_BODY, RIGID_BODY_MARKER, MARKER = "Rigid Body", "Rigid Body Marker", "Marker"
ERROR_QUANTITIES = ("Mean Marker Error", "Error Per Marker")  # 1.23 and 1.21 names of the same column
SKIPPED_QUANTITIES = ("Marker Quality",)  # a 0-1 score per rigid-body marker, not kept
QUATERNION_AXES = (("Rotation", "X"), ("Rotation", "Y"), ("Rotation", "Z"), ("Rotation", "W"))
POSITION_AXES = (("Position", "X"), ("Position", "Y"), ("Position", "Z"))
HEADER_LINES = 7  # data starts on line 8


@dataclass(frozen=True)
class RigidBodyTrack:
    """One rigid body over the take; NaN rows (position and quaternion together) are occluded frames."""

    name: str
    id: str  # Motive's asset ID, quotes removed
    position_m: npt.NDArray[np.float64]  # (N, 3) m, Motive's global frame (Coordinate Space)
    quat_xyzw: npt.NDArray[np.float64]  # (N, 4) orientation in the same frame, scalar last
    mean_marker_error: npt.NDArray[np.float64] | None  # (N,) m, or None where the export has no error column


@dataclass(frozen=True)
class MotiveTake:
    """One exported take: header values as written, arrays in meters and seconds."""

    format_version: str
    take_name: str
    capture_frame_rate: float  # Hz
    export_frame_rate: float  # Hz
    capture_start_time: str  # in the exporting machine's locale ("2016-01-05 03.49.50.755 PM"), not parsed
    total_frames: int  # "Total Frames in Take"
    rotation_type: str  # always "Quaternion"
    length_units: str  # units of the file's lengths; the arrays here are always in meters
    frame: npt.NDArray[np.int64]  # (N,) Motive frame numbers
    t_s: npt.NDArray[np.float64]  # (N,) s, capture clock, strictly increasing
    rigid_bodies: dict[str, RigidBodyTrack]
    markers: dict[str, npt.NDArray[np.float64]]  # name -> (N, 3) m, labeled and unlabeled markers
    rigid_body_markers: dict[str, npt.NDArray[np.float64]] = field(
        default_factory=dict
    )  # name -> (N, 3) m, where the solved rigid body puts each of its markers
    warnings: tuple[
        str, ...
    ] = ()  # what was read despite a fault (a frame count unlike the rows), one line each


@dataclass
class _Asset:
    """Columns of one asset, gathered from the header: (quantity, axis) -> column index."""

    kind: str
    name: str
    id: str
    columns: dict[tuple[str, str], int]


def read_motive_csv(path: str | Path) -> MotiveTake:
    """Read a Motive CSV export, checking its header, columns, numbers and time order."""
    path = Path(path)
    rows = read_csv_rows(path)
    if len(rows) <= HEADER_LINES:
        raise FormatError(
            path,
            f"line {len(rows) + 1}",
            "file ends inside the header",
            f"{HEADER_LINES} header lines, then frames",
        )
    info = _read_key_values(path, rows[0])
    version = info["Format Version"]
    require_choice(path, 'line 1, "Format Version"', version, SUPPORTED_VERSIONS, "format version")
    if info["Rotation Type"] != ROTATION_TYPE:
        raise FormatError(
            path,
            'line 1, "Rotation Type"',
            f'rotation type "{info["Rotation Type"]}" is not supported',
            'Quaternion (re-export with Rotation Type "Quaternion")',
        )
    require_choice(path, 'line 1, "Length Units"', info["Length Units"], METERS_PER_UNIT, "length units")
    scale = METERS_PER_UNIT[info["Length Units"]]
    if any(rows[1]):
        raise FormatError(path, "line 2", "not blank", "a blank line after the key/value line")

    axis_row = rows[6]
    time_column = _leading_columns(path, axis_row)
    assets = _read_assets(path, rows[2:7], first_column=len(_leading_names(axis_row)))
    cells = cell_table(path, rows[HEADER_LINES:], HEADER_LINES + 1, len(axis_row))
    locate = csv_line_locator(HEADER_LINES + 1)
    frame = parse_ints(path, cells[:, 0], "Frame", locate)
    used = sorted({0, time_column} | {i for asset in assets for i in asset.columns.values()})
    names = [_column_name(rows, i) for i in used]
    values, blank = parse_floats(path, cells[:, used], names, locate, blank_is_nan=True)
    time_at = used.index(time_column)
    blank[:, 0] = blank[:, time_at] = False  # frame and time are never occluded: a blank there is a fault
    check_finite(path, values, names, locate, allowed_nan=blank)
    check_increasing(path, frame, "Frame", locate, what="frame numbers")
    t_s = values[:, time_at].copy()
    check_increasing(path, t_s, axis_row[time_column], locate)
    warnings = _frame_count_warnings(path, info, len(frame))

    position = {column: k for k, column in enumerate(used)}
    take = MotiveTake(
        format_version=version,
        take_name=info["Take Name"],
        capture_frame_rate=_header_float(path, info, "Capture Frame Rate"),
        export_frame_rate=_header_float(path, info, "Export Frame Rate"),
        capture_start_time=info["Capture Start Time"],
        total_frames=_header_int(path, info, "Total Frames in Take"),
        rotation_type=info["Rotation Type"],
        length_units=info["Length Units"],
        frame=frame,
        t_s=t_s,
        rigid_bodies={},
        markers={},
        rigid_body_markers={},
        warnings=warnings,
    )
    for asset in assets:
        xyz = _gather(values, position, asset, POSITION_AXES) * scale
        if asset.kind == RIGID_BODY:
            quat = _gather(values, position, asset, QUATERNION_AXES)
            occluded = np.isnan(xyz).any(axis=1) | np.isnan(quat).any(axis=1)
            xyz[occluded] = np.nan
            quat[occluded] = np.nan
            error = next((asset.columns[(q, "")] for q in ERROR_QUANTITIES if (q, "") in asset.columns), None)
            take.rigid_bodies[asset.name] = RigidBodyTrack(
                name=asset.name,
                id=asset.id,
                position_m=xyz,
                quat_xyzw=quat,
                mean_marker_error=None if error is None else values[:, position[error]] * scale,
            )
        elif asset.kind == RIGID_BODY_MARKER:
            take.rigid_body_markers[asset.name] = xyz
        else:
            take.markers[asset.name] = xyz
    logger.info(
        "read %d frames, %d rigid bodies, %d markers from %s",
        len(frame),
        len(take.rigid_bodies),
        len(take.markers),
        path,
    )
    return take


def write_motive_csv(path: str | Path, take: MotiveTake) -> None:
    """Write ``take`` as a Motive 1.23 export in meters (CRLF, Type/Name/ID rows, blank cells for NaN)."""
    path = Path(path)
    n = len(take.t_s)
    if n == 0:
        raise FormatError(path, "t_s", "no frames", "at least one frame")
    if np.shape(take.frame) != (n,):
        raise FormatError(path, "frame", f"shape {np.shape(take.frame)}", f"({n},)")
    t_s = np.asarray(take.t_s, dtype=np.float64)
    check_finite(path, t_s[:, None], ("Time (Seconds)",), _frame)
    check_increasing(path, np.asarray(take.frame), "Frame", _frame, what="frame numbers")
    check_increasing(path, t_s, "Time (Seconds)", _frame)
    # One entry per written column: (type, name, ID, quantity, axis, (N,) values).
    blocks: list[tuple[str, str, str, str, str, npt.NDArray[np.float64]]] = []
    for name, body in take.rigid_bodies.items():
        quat = _checked(path, f"{name}.quat_xyzw", body.quat_xyzw, (n, 4))
        xyz = _checked(path, f"{name}.position_m", body.position_m, (n, 3))
        for k, (quantity, axis) in enumerate(QUATERNION_AXES):
            blocks.append((RIGID_BODY, name, body.id, quantity, axis, quat[:, k]))
        for k, (quantity, axis) in enumerate(POSITION_AXES):
            blocks.append((RIGID_BODY, name, body.id, quantity, axis, xyz[:, k]))
        if body.mean_marker_error is not None:
            error = _checked(path, f"{name}.mean_marker_error", body.mean_marker_error, (n,))
            blocks.append((RIGID_BODY, name, body.id, ERROR_QUANTITIES[0], "", error))
    for kind, group in ((RIGID_BODY_MARKER, take.rigid_body_markers), (MARKER, take.markers)):
        for name, positions in group.items():
            xyz = _checked(path, name, positions, (n, 3))
            for k, (quantity, axis) in enumerate(POSITION_AXES):
                blocks.append((kind, name, "", quantity, axis, xyz[:, k]))

    info = [
        ("Format Version", WRITTEN_VERSION),
        ("Take Name", take.take_name),
        ("Take Notes", ""),
        ("Capture Frame Rate", f"{take.capture_frame_rate:.6f}"),
        ("Export Frame Rate", f"{take.export_frame_rate:.6f}"),
        ("Capture Start Time", take.capture_start_time),
        ("Total Frames in Take", str(take.total_frames)),
        ("Total Exported Frames", str(n)),
        ("Rotation Type", ROTATION_TYPE),
        ("Length Units", "Meters"),
        ("Coordinate Space", "Global"),
    ]
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\r\n")
    writer.writerow([cell for pair in info for cell in pair])
    writer.writerow([])
    writer.writerow(["", "Type"] + [b[0] for b in blocks])
    writer.writerow(["", "Name"] + [b[1] for b in blocks])
    writer.writerow(["", "ID"] + [b[2] for b in blocks])
    writer.writerow(["", ""] + [b[3] for b in blocks])
    writer.writerow(["Frame", "Time (Seconds)"] + [b[4] for b in blocks])
    data = np.column_stack([t_s] + [b[5] for b in blocks])
    for frame, row in zip(np.asarray(take.frame).tolist(), data.tolist(), strict=True):
        text.write(
            ",".join([str(frame)] + ["" if math.isnan(value) else repr(value) for value in row]) + "\r\n"
        )
    write_text_atomic(path, text.getvalue())
    logger.info("wrote %d frames to %s", n, path)


def _read_key_values(path: Path, row: list[str]) -> dict[str, str]:
    """Line 1: ``key,value,key,value,...``; every key the reader needs must be there."""
    if len(row) % 2:
        raise FormatError(path, "line 1", f"{len(row)} fields", "key,value pairs (Motive CSV header)")
    info = dict(zip(row[0::2], row[1::2], strict=True))
    for key in REQUIRED_KEYS:
        if key not in info:
            raise FormatError(path, "line 1", f'missing key "{key}"', "a Motive CSV export header")
    return info


def _leading_names(axis_row: list[str]) -> list[str]:
    names: list[str] = []
    for name in axis_row:
        if name not in LEADING_COLUMNS:
            break
        names.append(name)
    return names


def _leading_columns(path: Path, axis_row: list[str]) -> int:
    """Check line 7 starts with Frame and a time column (TimeCode allowed); return the time column's index."""
    leading = _leading_names(axis_row)
    if not leading or leading[0] != "Frame":
        raise FormatError(path, "line 7, column 1", f'"{axis_row[0] if axis_row else ""}"', '"Frame"')
    times = [i for i, name in enumerate(leading) if name in TIME_COLUMNS]
    if len(times) != 1:
        raise FormatError(
            path,
            "line 7",
            'missing column "Time (Seconds)"' if not times else "two time columns",
            'one "Time (Seconds)" or "Time" column after "Frame"',
        )
    return times[0]


def _read_assets(path: Path, header: list[list[str]], first_column: int) -> list[_Asset]:
    """Group the columns of lines 3-7 by asset and check each has the quantities its type needs."""
    types, names, ids, quantities, axes = header
    width = len(axes)
    for offset, row in enumerate(header[:4]):
        if len(row) != width:
            raise FormatError(
                path, f"line {3 + offset}", f"{len(row)} fields", f"{width} fields as in line 7"
            )
    assets: dict[tuple[str, str], _Asset] = {}
    for i in range(first_column, width):
        kind, name, quantity, axis = types[i], names[i], quantities[i], axes[i]
        where = f"line 3, column {i + 1}"
        if kind not in (RIGID_BODY, RIGID_BODY_MARKER, MARKER):
            raise FormatError(
                path,
                where,
                f'asset type "{kind}" is not supported',
                f'"{RIGID_BODY}", "{RIGID_BODY_MARKER}" or "{MARKER}"',
            )
        if quantity in SKIPPED_QUANTITIES:
            continue
        known = QUATERNION_AXES + POSITION_AXES if kind == RIGID_BODY else POSITION_AXES
        if (quantity, axis) not in known and not (
            kind == RIGID_BODY and axis == "" and quantity in ERROR_QUANTITIES
        ):
            raise FormatError(
                path,
                f"line 6, column {i + 1}",
                f'"{quantity}" "{axis}" for a {kind}',
                "Rotation X/Y/Z/W, Position X/Y/Z or a marker error column",
            )
        asset = assets.setdefault((kind, name), _Asset(kind, name, ids[i], {}))
        if (quantity, axis) in asset.columns:
            raise FormatError(
                path,
                f'line 4, column {i + 1} "{name}"',
                f"second {quantity} {axis} column for one {kind}",
                "unique asset names",
            )
        asset.columns[(quantity, axis)] = i
    for asset in assets.values():
        for quantity, axis in QUATERNION_AXES + POSITION_AXES if asset.kind == RIGID_BODY else POSITION_AXES:
            if (quantity, axis) not in asset.columns:
                raise FormatError(
                    path,
                    f'line 4, "{asset.name}"',
                    f"missing column {quantity} {axis}",
                    f"a complete {asset.kind}",
                )
    return list(assets.values())


def _gather(
    values: npt.NDArray[np.float64],
    position: dict[int, int],
    asset: _Asset,
    axes: tuple[tuple[str, str], ...],
) -> npt.NDArray[np.float64]:
    """The (N, len(axes)) values of one asset's columns; ``position`` maps file columns to columns of ``values``."""
    return values[:, [position[asset.columns[axis]] for axis in axes]]


def _column_name(rows: list[list[str]], column: int) -> str:
    """A readable name for a data column in messages: ``Frame``, ``Time (Seconds)``, ``RigidBody Position X``."""
    kind, name, quantity, axis = rows[2][column], rows[3][column], rows[5][column], rows[6][column]
    if kind in ("", "Type"):
        return axis
    return " ".join(part for part in (name, quantity, axis) if part)


def _frame_count_warnings(path: Path, info: dict[str, str], rows: int) -> tuple[str, ...]:
    """A take trimmed after export, or cut off at a whole line when the recorder died, has fewer (or more)
    frame lines than line 1 says: the lines there are read, with a warning naming both counts. A line cut
    mid-row is still rejected by ``cell_table``."""
    key = "Total Exported Frames" if "Total Exported Frames" in info else "Total Frames in Take"
    expected = _header_int(path, info, key)
    if rows == expected:
        return ()
    warning = f'{path.name}: line 1, "{key}": {expected} but the file has {rows} frame lines; read the {rows}'
    logger.warning(warning)
    return (warning,)


def _header_float(path: Path, info: dict[str, str], key: str) -> float:
    try:
        return float(info[key])
    except ValueError:
        raise FormatError(path, f'line 1, "{key}"', f'"{info[key]}" is not a number', "a number") from None


def _header_int(path: Path, info: dict[str, str], key: str) -> int:
    try:
        return int(info[key])
    except ValueError:
        raise FormatError(
            path, f'line 1, "{key}"', f'"{info[key]}" is not an integer', "an integer"
        ) from None


def _checked(path: Path, name: str, array: npt.ArrayLike, shape: tuple[int, ...]) -> npt.NDArray[np.float64]:
    """``array`` as float64 after checking its shape and that it holds no inf (NaN is an occluded value)."""
    array = np.asarray(array, dtype=np.float64)
    if array.shape != shape:
        raise FormatError(path, name, f"shape {array.shape}", f"{shape}")
    if np.isinf(array).any():
        raise FormatError(path, name, "inf", "finite numbers, or NaN for occluded frames")
    return array


def _frame(row: int) -> str:
    return f"frame {row}"
