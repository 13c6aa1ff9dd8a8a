"""The ``.tactile`` log: 3-axis force per taxel per frame, written frame by frame while recording.

PaXini publishes no file format, so this one is ours (docs/formats/devices.md). Little-endian throughout::

    bytes 0-7    magic b"TDXTACT\\0"
    bytes 8-11   uint32 format version (1)
    bytes 12-15  uint32 length L of the JSON header
    bytes 16-    L bytes of UTF-8 JSON, space-padded so records start on a multiple of 8
    then         fixed-size records: float64 t_s, then T x 3 float32 forces (Fx, Fy, Fz) in N

Fx and Fy are tangential and Fz is normal to the pad. A recording that crashed leaves whole records and at most
one partial one, which the reader reports by record index and byte offset. Times are the tactile driver's clock.
"""

from __future__ import annotations

import json
import logging
import struct
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from formats.atomic import AtomicWriter, atomic_path
from formats.errors import FormatError
from formats.timeseries import Locate, check_finite, check_increasing, require_choice

logger = logging.getLogger(__name__)

MAGIC = b"TDXTACT\0"
VERSION = 1
PREAMBLE = struct.Struct("<8sII")  # magic, version, JSON header length
UNITS = "N"
AXES = ("Fx", "Fy", "Fz")  # two tangential, then normal to the pad
TIME_DTYPE = "<f8"
FORCE_DTYPE = "<f4"  # the driver reports forces as float32; float64 would double the file for no precision
CHECK_RECORDS = 4096  # records checked at a time, so finiteness checks need no (N, T, 3) temporary


@dataclass(frozen=True)
class TactileLog:
    """One tactile recording; forces may be a read-only memmap over the file."""

    t_s: npt.NDArray[np.float64]  # (N,) s, tactile driver clock, strictly increasing
    forces: npt.NDArray[np.float32]  # (N, T, 3) N: Fx, Fy tangential, Fz normal; taxels in pad order
    pad_names: tuple[str, ...]  # P pad names
    taxels_per_pad: tuple[int, ...]  # P taxel counts, summing to T


def record_dtype(taxels: int) -> np.dtype:
    """The packed record: float64 time, then (taxels, 3) float32 forces; 8 + 12 * taxels bytes."""
    return np.dtype([("t_s", TIME_DTYPE), ("forces", FORCE_DTYPE, (taxels, len(AXES)))])


class TactileWriter(AtomicWriter):
    """Checks and counts the frames of a tactile recording; each storage appends them in ``_append``
    (this module's ``.tactile`` log, formats/tactile_rosbag2.py's bag). A context manager, as AtomicWriter."""

    def __init__(
        self, path: Path, pad_names: tuple[str, ...], taxels_per_pad: tuple[int, ...], stack: ExitStack
    ):
        self.path = path
        self.pad_names = pad_names
        self.taxels_per_pad = taxels_per_pad
        self.frames = 0
        self._shape = (sum(taxels_per_pad), len(AXES))
        self._last_t_s: float | None = None
        self._stack = stack

    def add_frame(self, t_s: float, forces: npt.ArrayLike) -> None:
        """Append one frame: ``forces`` (T, 3) in N (Fx, Fy, Fz), at ``t_s`` seconds after the previous frame."""
        forces = np.asarray(forces)
        where = f"frame {self.frames}"
        if forces.shape != self._shape:
            raise FormatError(self.path, f"{where}, forces", f"shape {forces.shape}", f"{self._shape}")
        if not np.isfinite(t_s) or not np.isfinite(forces).all():
            raise FormatError(self.path, where, "NaN or inf in time or forces", "finite numbers")
        if self._last_t_s is not None and not t_s > self._last_t_s:
            raise FormatError(
                self.path, f"{where}, t_s", f"{float(t_s)!r} after {self._last_t_s!r}", "increasing time"
            )
        self._append(float(t_s), forces)
        self._last_t_s = float(t_s)
        self.frames += 1

    def close(self) -> None:
        """Finish the recording and rename it into place."""
        self._stack.close()
        logger.info("wrote %d tactile frames to %s", self.frames, self.path)

    def _append(self, t_s: float, forces: npt.NDArray) -> None:
        raise NotImplementedError


class TactileLogWriter(TactileWriter):
    """Appends frames to a ``.tactile`` log under a temporary name, renamed into place at close.

    Use as a context manager: ``with TactileLogWriter.create(path, pads, counts) as log: log.add_frame(t, f)``.
    """

    def __init__(
        self,
        path: Path,
        pad_names: tuple[str, ...],
        taxels_per_pad: tuple[int, ...],
        stack: ExitStack,
        file: BinaryIO,
    ):
        super().__init__(path, pad_names, taxels_per_pad, stack)
        self._dtype = record_dtype(sum(taxels_per_pad))
        self._file = file

    @classmethod
    def create(
        cls, path: str | Path, pad_names: Sequence[str], taxels_per_pad: Sequence[int]
    ) -> TactileLogWriter:
        """Start a log at ``path`` for these pads (one taxel count per pad) and write its header."""
        path = Path(path)
        pad_names, taxels_per_pad = tuple(pad_names), tuple(int(n) for n in taxels_per_pad)
        check_layout(path, pad_names, taxels_per_pad)
        stack = ExitStack()
        tmp = stack.enter_context(atomic_path(path))
        file = stack.enter_context(tmp.open("wb"))
        file.write(encode_header(pad_names, taxels_per_pad))
        return cls(path, pad_names, taxels_per_pad, stack, file)

    def _append(self, t_s: float, forces: npt.NDArray) -> None:
        record = np.empty((), dtype=self._dtype)
        record["t_s"] = t_s
        record["forces"] = forces
        self._file.write(record.tobytes())


def encode_header(pad_names: tuple[str, ...], taxels_per_pad: tuple[int, ...]) -> bytes:
    """Preamble plus space-padded JSON header; its length is a multiple of 8 so records are aligned."""
    header = {
        "pad_names": list(pad_names),
        "taxels_per_pad": list(taxels_per_pad),
        "units": UNITS,
        "axes": list(AXES),
        "time_dtype": TIME_DTYPE,
        "force_dtype": FORCE_DTYPE,
    }
    body = json.dumps(header).encode("utf-8")
    body += b" " * (-(PREAMBLE.size + len(body)) % 8)
    return PREAMBLE.pack(MAGIC, VERSION, len(body)) + body


def read_tactile_log(path: str | Path) -> TactileLog:
    """Read a ``.tactile`` log, checking its header, that it ends on a whole record, values and time order.

    ``forces`` is a read-only memmap: the file's forces are never all in memory at once.
    """
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise FormatError(path, None, "file is empty", "a .tactile header and records")
    with path.open("rb") as file:
        preamble = file.read(PREAMBLE.size)
        if len(preamble) < PREAMBLE.size:
            raise FormatError(
                path, "header", f"file ends at byte {len(preamble)}", f"a {PREAMBLE.size}-byte preamble"
            )
        magic, version, header_bytes = PREAMBLE.unpack(preamble)
        if magic != MAGIC:
            raise FormatError(path, "bytes 0-7", f"magic {magic!r}", f"{MAGIC!r} (a .tactile log)")
        if version != VERSION:
            raise FormatError(path, "bytes 8-11", f"format version {version}", f"{VERSION}")
        body = file.read(header_bytes)
    if len(body) < header_bytes:
        raise FormatError(
            path,
            "header",
            f"file ends at byte {size} inside the {header_bytes}-byte JSON header",
            "a complete header",
        )
    pad_names, taxels_per_pad = _parse_header(path, body)
    dtype = record_dtype(sum(taxels_per_pad))
    offset = PREAMBLE.size + header_bytes
    records, partial = divmod(size - offset, dtype.itemsize)
    if partial:
        start = offset + records * dtype.itemsize
        raise FormatError(
            path,
            f"record {records} at byte {start}",
            f"{partial} of {dtype.itemsize} bytes (truncated while recording?)",
            "whole records",
        )
    if records == 0:
        raise FormatError(path, f"byte {offset}", "no records", "at least one frame")
    table = np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(records,))
    t_s = np.array(table["t_s"])
    check_finite(path, t_s[:, None], ("t_s",), _record_locator(offset, dtype.itemsize, 0))
    check_increasing(path, t_s, "t_s", _record_locator(offset, dtype.itemsize, 0))
    forces = table["forces"]
    check_forces_finite(path, forces, lambda start: _record_locator(offset, dtype.itemsize, start))
    return TactileLog(t_s=t_s, forces=forces, pad_names=pad_names, taxels_per_pad=taxels_per_pad)


def check_forces_finite(
    path: Path, forces: npt.NDArray[np.float32], locator: Callable[[int], Locate]
) -> None:
    """Reject NaN and inf in (N, T, 3) ``forces``, CHECK_RECORDS frames at a time; ``locator(start)``
    is the ``locate`` of frames counted from frame ``start``."""
    names = [f"forces[{taxel}, {axis}]" for taxel in range(forces.shape[1]) for axis in AXES]
    for start in range(0, len(forces), CHECK_RECORDS):
        chunk = forces[start : start + CHECK_RECORDS]
        check_finite(path, chunk.reshape(len(chunk), -1), names, locator(start))


def _record_locator(offset: int, record_bytes: int, first: int) -> Locate:
    """``locate`` for records counted from ``first``: ``"record 7 at byte 4136"``."""

    def locate(row: int) -> str:
        return f"record {first + row} at byte {offset + (first + row) * record_bytes}"

    return locate


def _parse_header(path: Path, body: bytes) -> tuple[tuple[str, ...], tuple[int, ...]]:
    """Decode and check the JSON header; return pad names and taxels per pad."""
    try:
        header = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise FormatError(path, "header", f"not JSON ({error})", "a UTF-8 JSON object") from None
    if not isinstance(header, dict):
        raise FormatError(path, "header", f"JSON {type(header).__name__}", "a JSON object")
    for key in ("pad_names", "taxels_per_pad", "units", "axes", "time_dtype", "force_dtype"):
        if key not in header:
            raise FormatError(path, "header", f'missing key "{key}"', "a .tactile header")
    require_choice(path, 'header, "units"', str(header["units"]), (UNITS,), "units")
    if header["axes"] != list(AXES):
        raise FormatError(path, 'header, "axes"', f"{header['axes']}", f"{list(AXES)}")
    for key, expected in (("time_dtype", TIME_DTYPE), ("force_dtype", FORCE_DTYPE)):
        require_choice(path, f'header, "{key}"', str(header[key]), (expected,), "dtype")
    pad_names, taxels_per_pad = header["pad_names"], header["taxels_per_pad"]
    if not isinstance(pad_names, list) or not all(isinstance(n, str) for n in pad_names):
        raise FormatError(path, 'header, "pad_names"', f"{pad_names!r}", "a list of names")
    if not isinstance(taxels_per_pad, list) or not all(isinstance(n, int) for n in taxels_per_pad):
        raise FormatError(path, 'header, "taxels_per_pad"', f"{taxels_per_pad!r}", "a list of integers")
    check_layout(path, tuple(pad_names), tuple(taxels_per_pad))
    return tuple(pad_names), tuple(taxels_per_pad)


def check_layout(path: Path, pad_names: tuple[str, ...], taxels_per_pad: tuple[int, ...]) -> None:
    if not pad_names or len(set(pad_names)) != len(pad_names):
        raise FormatError(path, "pad_names", f"{list(pad_names)}", "one or more unique pad names")
    if len(taxels_per_pad) != len(pad_names) or min(taxels_per_pad) < 1:
        raise FormatError(
            path,
            "taxels_per_pad",
            f"{list(taxels_per_pad)}",
            f"{len(pad_names)} positive counts, one per pad",
        )
