"""Confinement of paths named inside manifests to the folder that holds the manifest."""

from __future__ import annotations

from pathlib import Path, PurePosixPath

from formats.errors import FormatError


def confined_path(root: Path, relative: str, manifest: Path, field: str) -> Path:
    """Resolve ``relative`` under ``root``, refusing absolute paths, ``..`` and symlinks out.

    ``manifest`` and ``field`` name the place the path came from, for the error message.
    """
    posix = PurePosixPath(relative)
    if not relative or posix.is_absolute() or Path(relative).is_absolute() or "\\" in relative:
        raise FormatError(
            manifest,
            field,
            f"path {relative!r} is absolute or empty",
            "a path relative to the session folder",
        )
    if ".." in posix.parts:
        raise FormatError(
            manifest, field, f"path {relative!r} leaves the session folder", "no '..' components"
        )
    resolved_root = root.resolve()
    resolved = (root / posix).resolve()
    if resolved != resolved_root and resolved_root not in resolved.parents:
        raise FormatError(
            manifest,
            field,
            f"path {relative!r} resolves outside the session folder (symlink)",
            "a file inside the session folder",
        )
    return resolved
