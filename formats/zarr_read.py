"""Reading zarr stores that may be damaged: every metadata file is checked as UTF-8 JSON before zarr
parses it, so a fault names the member file; chunk reads turn a codec's failure into a FormatError
naming the array."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from formats.decoding import decoding
from formats.errors import FormatError

METADATA_NAMES = frozenset({".zgroup", ".zarray", ".zattrs", ".zmetadata", "zarr.json"})


def open_group(path: Path, expected: str, zarr_format: int | None = None) -> zarr.Group:
    """The zarr group at ``path``, read-only, after every metadata file below it parsed as JSON.

    ``zarr_format``: 2 or 3 to require one, None for either."""
    check_metadata(path, expected)
    with decoding(path, expected):
        try:
            return zarr.open_group(path, mode="r", zarr_format=zarr_format)
        except zarr.errors.GroupNotFoundError:
            raise FormatError(path, None, f"not a zarr v{zarr_format or '2 or v3'} group", expected) from None


def check_metadata(path: Path, expected: str) -> None:
    """Reject the first metadata file below ``path`` that is a folder, not UTF-8 or not JSON."""
    for member in sorted(p for p in path.rglob("*") if p.name in METADATA_NAMES):
        where = member.relative_to(path).as_posix()
        if member.is_dir():
            raise FormatError(path, where, "is a folder", "a zarr metadata file")
        with decoding(path, expected, where):
            data = member.read_bytes()
        try:
            json.loads(data.decode("utf-8"))
        except UnicodeDecodeError as error:
            raise FormatError(
                path, where, f"byte {error.start} is not UTF-8", "UTF-8 JSON zarr metadata"
            ) from None
        except json.JSONDecodeError as error:
            raise FormatError(
                path, f"{where}: line {error.lineno}", f"invalid JSON ({error.msg})", "zarr metadata"
            ) from None


def read_array(path: Path, array: Any, key: str, region: Any = slice(None)) -> np.ndarray:
    """``array[region]`` as numpy; a chunk its codec cannot decode names ``key``."""
    with decoding(path, "chunks that decode to the array's shape", key):
        return np.asarray(array[region])
