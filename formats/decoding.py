"""Where a library's failure to decode damaged bytes becomes the one-line FormatError.

Readers validate what they parse; this module covers what happens before that: bytes that are not
UTF-8, and the exceptions that the decompressors, the zip and zarr readers, the bag and MCAP readers
and protobuf raise for bytes they cannot decode. Each reader wraps the library call, so the message
names the file and what it was read as, never the library's traceback.
"""

from __future__ import annotations

import contextlib
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

from formats.errors import FormatError

# What a decoder raises for damaged input: OSError covers bz2, lzma and gzip streams and a path that
# is a folder; ValueError covers JSON, numpy and the zarr metadata parsers; RuntimeError is what
# numcodecs' blosc and lz4 raise; EOFError and struct.error are cut-off streams; KeyError and
# IndexError are tables (zip members, bag connections, zarr chunk grids) that point past their end.
DECODE_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    EOFError,
    ValueError,
    RuntimeError,
    struct.error,
    zlib.error,
    KeyError,
    IndexError,
    TypeError,
)
_MESSAGE_CHARS = 160  # enough for a library's reason, short enough to stay one readable line


def describe(error: BaseException) -> str:
    """The first line of a library exception, with its type, cut to one readable line."""
    text = str(error).strip().splitlines()[0] if str(error).strip() else ""
    if len(text) > _MESSAGE_CHARS:
        text = text[: _MESSAGE_CHARS - 3] + "..."
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


@contextlib.contextmanager
def decoding(
    path: str | Path,
    expected: str,
    field: str | None = None,
    library_errors: tuple[type[BaseException], ...] = (),
) -> Iterator[None]:
    """Turn a decoder's exception inside the block into ``FormatError(path, field, "cannot be decoded ...")``.

    ``library_errors``: a library's own exception types for damaged input, beside DECODE_ERRORS. A
    FormatError raised inside (a reader's own check) passes through unchanged.
    """
    try:
        yield
    except FormatError:
        raise
    except DECODE_ERRORS + library_errors as error:
        problem = (
            "is a folder"
            if isinstance(error, IsADirectoryError)
            else f"cannot be decoded ({describe(error)})"
        )
        raise FormatError(path, field, problem, expected) from None


def decode_utf8(path: Path, data: bytes, expected: str) -> str:
    """``data`` as UTF-8 text (a BOM is dropped); the first invalid byte is named with its line."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data[: error.start].count(b"\n") + 1
        raise FormatError(path, f"line {line}", f"byte {error.start} is not UTF-8", expected) from None


def read_utf8(path: str | Path, expected: str) -> str:
    """The file at ``path`` as UTF-8 text; a missing, unreadable or non-UTF-8 file is a FormatError."""
    path = Path(path)
    with decoding(path, expected):
        data = path.read_bytes()
    return decode_utf8(path, data, expected)
