"""Raw session format v1: a folder with ``session.json`` and one file per stream.

See docs/formats/raw-session.md; the manifest's fields are defined by schemas/session.schema.json.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formats.atomic import write_text_atomic
from formats.decoding import read_utf8
from formats.errors import FormatError
from formats.paths import confined_path
from formats.schema import validate

MANIFEST_NAME = "session.json"
FORMAT_NAME = "transdex-session"
FORMAT_VERSION = 1

# Which stream kinds each stream name may have: the device's own file, or a ROS 2 rosbag2 folder.
KINDS_OF_STREAM = {
    "robot": ("robot_csv", "robot_rosbag2"),
    "glove": ("manus_csv",),
    "mocap": ("motive_csv",),
    "tactile": ("tactile_log", "tactile_rosbag2"),
}
CAMERA_KINDS = ("realsense_bag", "realsense_rosbag2")  # a ROS1 bag file, or a ROS 2 wrapper's bag folder
FOLDER_KINDS = ("realsense_rosbag2", "robot_rosbag2", "tactile_rosbag2")  # streams whose path is a folder
# The keys of a stream's optional ``topics``, per kind: the topics its reader reads, renamed from their
# defaults (formats/robot_rosbag2.py's RobotTopics, formats/tactile_rosbag2.py's DEFAULT_TOPIC).
TOPIC_KEYS = {"robot_rosbag2": ("joint_states", "target_ee", "target_hand"), "tactile_rosbag2": ("forces",)}


@dataclass(frozen=True)
class StreamEntry:
    """One stream of a session: its file, its kind, and how its clock maps to the session clock."""

    name: str
    kind: str
    path: Path  # resolved, confined to the session folder
    relative_path: str
    clock_offset_s: float  # session time = device time + clock_offset_s
    rate_hz: float
    namespace: str | None = (
        None  # realsense_rosbag2: the camera's topic namespace; None: the wrapper's default
    )
    topics: dict[str, str] = field(default_factory=dict)  # robot_/tactile_rosbag2: renamed topics by key


@dataclass(frozen=True)
class Session:
    """A validated session folder. Stream files exist and lie inside the folder; their contents are
    validated by their own readers."""

    root: Path
    manifest_path: Path
    rig_path: Path
    task: str
    operator: str
    success: bool
    start_time: str
    streams: dict[str, StreamEntry]
    document: dict[str, Any]

    @property
    def camera_names(self) -> list[str]:
        """Names of the cameras recorded, sorted."""
        return sorted(name.split("/", 1)[1] for name in self.streams if name.startswith("camera/"))


def is_session_dir(path: Path) -> bool:
    """Whether ``path`` is a folder holding a session manifest."""
    return path.is_dir() and (path / MANIFEST_NAME).is_file()


def read_session(root: str | Path) -> Session:
    """Read and validate ``root/session.json``: schema, stream kinds, confined paths, files present."""
    root = Path(root)
    manifest = root / MANIFEST_NAME
    if not root.is_dir():
        raise FormatError(root, None, "not a folder", "a session folder")
    if not manifest.is_file():
        raise FormatError(root, None, f"no {MANIFEST_NAME}", "a session folder with a manifest")
    text = read_utf8(manifest, "a UTF-8 JSON session manifest")
    if not text.strip():
        raise FormatError(manifest, None, "empty file", "a JSON session manifest")
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise FormatError(manifest, f"line {error.lineno}", f"invalid JSON ({error.msg})") from None
    if (
        isinstance(document, dict)
        and document.get("format") == FORMAT_NAME
        and document.get("version") != FORMAT_VERSION
    ):
        raise FormatError(
            manifest, "version", f"unsupported version {document.get('version')!r}", f"{FORMAT_VERSION}"
        )
    validate(document, "session", manifest)
    _check_start_time(document["start_time"], manifest)

    streams = {}
    for name in sorted(document["streams"]):
        entry = document["streams"][name]
        field = f"streams.{name}"
        allowed = CAMERA_KINDS if name.startswith("camera/") else KINDS_OF_STREAM[name]
        if entry["kind"] not in allowed:
            raise FormatError(
                manifest,
                f"{field}.kind",
                f"{entry['kind']!r} for stream {name!r}",
                " or ".join(repr(kind) for kind in allowed),
            )
        if "namespace" in entry and entry["kind"] != "realsense_rosbag2":
            raise FormatError(manifest, f"{field}.namespace", "given", "only for a realsense_rosbag2 stream")
        _check_topics(manifest, field, entry)
        path = confined_path(root, entry["path"], manifest, f"{field}.path")
        folder = entry["kind"] in FOLDER_KINDS
        if not (path.is_dir() if folder else path.is_file()):
            what = "folder" if folder else "file"
            raise FormatError(manifest, f"{field}.path", f"{what} {entry['path']!r} does not exist")
        streams[name] = StreamEntry(
            name=name,
            kind=entry["kind"],
            path=path,
            relative_path=entry["path"],
            clock_offset_s=float(entry["clock_offset_s"]),
            rate_hz=float(entry["rate_hz"]),
            namespace=entry.get("namespace"),
            topics=dict(entry.get("topics", {})),
        )
    rig_path = confined_path(root, document["rig"], manifest, "rig")
    if not rig_path.is_file():
        raise FormatError(manifest, "rig", f"file {document['rig']!r} does not exist")
    return Session(
        root=root,
        manifest_path=manifest,
        rig_path=rig_path,
        task=document["task"],
        operator=document["operator"],
        success=document["success"],
        start_time=document["start_time"],
        streams=streams,
        document=document,
    )


def _check_topics(manifest: Path, field: str, entry: dict[str, Any]) -> None:
    """A stream's ``topics`` names only topics its kind reads."""
    if "topics" not in entry:
        return
    keys = TOPIC_KEYS.get(entry["kind"])
    if keys is None:
        kinds = " or ".join(TOPIC_KEYS)
        raise FormatError(manifest, f"{field}.topics", "given", f"only for a {kinds} stream")
    for key in sorted(entry["topics"]):
        if key not in keys:
            raise FormatError(
                manifest,
                f"{field}.topics.{key}",
                f"not a topic of a {entry['kind']} stream",
                " or ".join(repr(k) for k in keys),
            )


def _check_start_time(value: str, manifest: Path) -> None:
    try:
        dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise FormatError(
            manifest, "start_time", f"{value!r} is not an ISO 8601 date-time", "e.g. 2026-01-31T12:00:00Z"
        ) from None


def manifest_document(
    *,
    rig: str,
    task: str,
    operator: str,
    success: bool,
    start_time: str,
    streams: dict[str, dict[str, Any]],
    notes: str = "",
    source: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Build a manifest document (validated when written)."""
    document: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "rig": rig,
        "task": task,
        "operator": operator,
        "success": success,
        "start_time": start_time,
        "notes": notes,
        "streams": streams,
    }
    if source is not None:
        document["source"] = source
    return document


def write_manifest(root: str | Path, document: dict[str, Any]) -> Path:
    """Validate and write ``root/session.json`` atomically (sorted keys: same input, same bytes)."""
    path = Path(root) / MANIFEST_NAME
    validate(document, "session", path)
    write_text_atomic(path, json.dumps(document, indent=2, sort_keys=True) + "\n")
    return path


def session_checksum(session: Session) -> str:
    """SHA-256 over the manifest, the rig and every stream file (sorted by stream name): the identity
    of a session's content, stored with each converted episode so re-conversion can skip it."""
    digest = hashlib.sha256()
    files = [session.manifest_path, session.rig_path]
    for name in sorted(session.streams):
        path = session.streams[name].path
        # A bag folder counts by its files, in name order.
        files += sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for path in files:
        digest.update(path.name.encode())
        with path.open("rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return "sha256:" + digest.hexdigest()
