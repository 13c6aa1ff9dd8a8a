"""Write-then-rename helpers: a reader never sees a half-written file or folder."""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Self

logger = logging.getLogger(__name__)


def _temporary_sibling(path: Path) -> Path:
    # Same folder as the target, so the final rename is atomic (same filesystem).
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def leftovers(path: Path) -> Iterator[tuple[Path, str, int]]:
    """Other processes' temporaries of ``path``: (sibling, "tmp" or "old", the writer's pid), sorted."""
    for kind in ("tmp", "old"):
        for sibling in sorted(path.parent.glob(f".{glob.escape(path.name)}.{kind}-*")):
            pid_text = sibling.name.rsplit("-", 1)[1]
            if pid_text.isdigit() and int(pid_text) != os.getpid():
                yield sibling, kind, int(pid_text)


def process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_dead_temporaries(path: Path) -> None:
    """Remove the temporaries of ``path`` that killed writers left (a live writer's stays).

    A writer killed between the two renames of a folder swap left ``.old-PID`` beside its finished
    ``.tmp-PID``: both stay, as the only copies of the previous and the new target.
    """
    found = list(leftovers(path))
    swapped = {pid for _, kind, pid in found if kind == "old"}
    for sibling, kind, pid in found:
        if kind == "tmp" and pid not in swapped and not process_alive(pid):
            logger.info("removing %s left by process %d", sibling, pid)
            _remove(sibling)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it into place, else remove it.

    Works for files and folders. An existing target is replaced only once the new one is complete.
    Temporaries of ``path`` left by killed writers are removed first, so an interrupted run's debris
    goes with the run that redoes its work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_dead_temporaries(path)
    tmp = _temporary_sibling(path)
    _remove(tmp)
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    if path.is_dir() and not path.is_symlink():
        # A folder cannot be renamed over a non-empty folder: move the old one aside first.
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        _remove(old)
        os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
    else:
        os.replace(tmp, path)


class AtomicWriter:
    """Context-manager half of a writer whose ``self._stack`` holds its ``atomic_path``: ``close()`` on
    success; on an exception the stack unwinds with it, so atomic_path removes the temporary instead of
    renaming it and no half-written file remains."""

    _stack: contextlib.ExitStack

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self._stack.__exit__(exc_type, exc, tb)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` through a temporary file and a rename."""
    write_bytes_atomic(path, text.encode("utf-8"))


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
