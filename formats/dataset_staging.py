"""Copy-on-write staging of a dataset folder: sealed chunks hard-linked, stale staging folders removed."""

from __future__ import annotations

import logging
import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path

from formats.atomic import _remove, leftovers, process_alive
from formats.errors import FormatError

logger = logging.getLogger(__name__)

DATA = "data"  # the group of the data arrays


def _chunk_time_index(relative: str) -> int | None:
    """Time index of a chunk file of an array: v2 "3.0.0" or "3/0/0", v3 "c/3/0/0" or "c.3.0.0"."""
    tokens = re.split(r"[./]", relative)
    if tokens and tokens[0] == "c":
        tokens = tokens[1:]
    if tokens and all(token.isdigit() for token in tokens):
        return int(tokens[0])
    return None


def _stage_copy(source: Path, staging: Path, sealed: Mapping[str, int]) -> int:
    """Mirror ``source`` into ``staging``: hard-link sealed chunks, copy everything else. Returns the link count.

    ``sealed[key]`` counts the chunks of ``data/key`` that lie wholly below the current length; an
    append only writes at or after that length, so those files are never opened for writing again.
    """
    links = 0
    for directory, subdirectories, files in os.walk(source):
        subdirectories.sort()
        relative_dir = Path(directory).relative_to(source)
        (staging / relative_dir).mkdir(parents=True, exist_ok=True)
        parts = relative_dir.parts
        for name in sorted(files):
            relative = relative_dir / name
            in_array = len(parts) >= 2 and parts[0] == DATA and parts[1] in sealed
            index = _chunk_time_index("/".join((*parts[2:], name))) if in_array else None
            if index is not None and index < sealed[parts[1]]:
                os.link(source / relative, staging / relative)
                links += 1
            else:
                shutil.copyfile(source / relative, staging / relative)
    return links


def _remove_stale_staging(path: Path) -> None:
    """Remove staging folders of ``path`` left by killed writers (``formats.atomic`` names them by pid).

    A live writer's folder makes this raise instead: one writer at a time per dataset.
    """
    for sibling, kind, pid in leftovers(path):
        if process_alive(pid):
            raise FormatError(
                path, None, f"{sibling.name} belongs to running process {pid}", "one writer at a time"
            )
        if kind == "old" and not path.exists():
            # Killed between the two renames of the swap: the previous dataset is in this folder.
            raise FormatError(
                path,
                None,
                f"missing, but {sibling.name} holds it from before an interrupted append",
                f"renaming {sibling.name} back to {path.name}",
            )
        logger.info("removing %s left by process %d", sibling, pid)
        _remove(sibling)
