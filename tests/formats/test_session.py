"""Session manifest: validation, path confinement, checksums."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from formats.errors import FormatError
from formats.session import manifest_document, read_session, session_checksum, write_manifest


def _make_session(root: Path, **overrides) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "rig.yaml").write_text("name: test\n")
    (root / "robot.csv").write_text("time_s\n")
    (root / "cameras").mkdir(exist_ok=True)
    (root / "cameras" / "wrist.bag").write_bytes(b"bag")
    streams = {
        "robot": {"kind": "robot_csv", "path": "robot.csv", "clock_offset_s": 0.25, "rate_hz": 100.0},
        "camera/wrist": {
            "kind": "realsense_bag",
            "path": "cameras/wrist.bag",
            "clock_offset_s": 0.0,
            "rate_hz": 30.0,
        },
    }
    document = manifest_document(
        rig="rig.yaml",
        task="pour",
        operator="tester",
        success=True,
        start_time="2026-01-31T12:00:00Z",
        streams=streams,
    )
    document.update(overrides)
    (root / "session.json").write_text(json.dumps(document))
    return root


def test_round_trip(tmp_path):
    root = _make_session(tmp_path / "s")
    session = read_session(root)
    assert session.task == "pour" and session.success is True
    assert session.camera_names == ["wrist"]
    assert session.streams["robot"].clock_offset_s == 0.25
    assert session.streams["camera/wrist"].path == (root / "cameras" / "wrist.bag").resolve()
    write_manifest(tmp_path / "s", session.document)
    assert read_session(root).document == session.document


def test_checksum_changes_with_content(tmp_path):
    root = _make_session(tmp_path / "s")
    first = session_checksum(read_session(root))
    assert first == session_checksum(read_session(root))
    (root / "robot.csv").write_text("time_s\n0.0\n")
    assert session_checksum(read_session(root)) != first


def _error(root: Path) -> str:
    with pytest.raises(FormatError) as info:
        read_session(root)
    return str(info.value)


def test_missing_manifest(tmp_path):
    (tmp_path / "s").mkdir()
    assert _error(tmp_path / "s") == "s: no session.json, expected a session folder with a manifest"


def test_empty_manifest(tmp_path):
    root = _make_session(tmp_path / "s")
    (root / "session.json").write_text("")
    assert _error(root) == "session.json: empty file, expected a JSON session manifest"


def test_invalid_json(tmp_path):
    root = _make_session(tmp_path / "s")
    (root / "session.json").write_text('{"format": ')
    assert _error(root) == "session.json: line 1: invalid JSON (Expecting value)"


def test_wrong_version(tmp_path):
    root = _make_session(tmp_path / "s", version=2)
    assert _error(root) == "session.json: version: unsupported version 2, expected 1"


def test_missing_field(tmp_path):
    root = _make_session(tmp_path / "s")
    document = json.loads((root / "session.json").read_text())
    del document["task"]
    (root / "session.json").write_text(json.dumps(document))
    assert _error(root) == "session.json: (top level): 'task' is a required property"


def test_unknown_field(tmp_path):
    root = _make_session(tmp_path / "s", colour="blue")
    assert (
        _error(root)
        == "session.json: (top level): Additional properties are not allowed ('colour' was unexpected)"
    )


def test_wrong_kind(tmp_path):
    root = _make_session(tmp_path / "s")
    document = json.loads((root / "session.json").read_text())
    document["streams"]["robot"]["kind"] = "manus_csv"
    (root / "session.json").write_text(json.dumps(document))
    assert (
        _error(root)
        == "session.json: streams.robot.kind: 'manus_csv' for stream 'robot', expected 'robot_csv' or 'robot_rosbag2'"
    )


def test_bad_start_time(tmp_path):
    root = _make_session(tmp_path / "s", start_time="yesterday")
    assert (
        _error(root)
        == "session.json: start_time: 'yesterday' is not an ISO 8601 date-time, expected e.g. 2026-01-31T12:00:00Z"
    )


@pytest.mark.parametrize(
    ("path", "message"),
    [
        (
            "/etc/passwd",
            "session.json: streams.robot.path: path '/etc/passwd' is absolute or empty, expected a path relative to the session folder",
        ),
        (
            "../outside.csv",
            "session.json: streams.robot.path: path '../outside.csv' leaves the session folder, expected no '..' components",
        ),
        ("missing.csv", "session.json: streams.robot.path: file 'missing.csv' does not exist"),
    ],
)
def test_paths_confined(tmp_path, path, message):
    root = _make_session(tmp_path / "s")
    document = json.loads((root / "session.json").read_text())
    document["streams"]["robot"]["path"] = path
    (root / "session.json").write_text(json.dumps(document))
    assert _error(root) == message


def test_symlink_out_of_folder(tmp_path):
    root = _make_session(tmp_path / "s")
    (tmp_path / "outside.csv").write_text("time_s\n")
    os.symlink(tmp_path / "outside.csv", root / "link.csv")
    document = json.loads((root / "session.json").read_text())
    document["streams"]["robot"]["path"] = "link.csv"
    (root / "session.json").write_text(json.dumps(document))
    assert _error(root) == (
        "session.json: streams.robot.path: path 'link.csv' resolves outside the session folder (symlink), "
        "expected a file inside the session folder"
    )


def _rosbag2_session(
    root: Path,
    stream: str = "camera/table",
    kind: str = "realsense_rosbag2",
    folder: str = "cameras/table",
    **entry,
) -> Path:
    """A session whose ``stream`` is a rosbag2 folder of ``kind``; ``entry``: more fields of that stream."""
    root = _make_session(root)
    (root / folder).mkdir()
    (root / folder / "metadata.yaml").write_text("bag")
    document = json.loads((root / "session.json").read_text())
    document["streams"][stream] = {
        "kind": kind,
        "path": folder,
        "clock_offset_s": 0.0,
        "rate_hz": 30.0,
    } | entry
    (root / "session.json").write_text(json.dumps(document))
    return root


def test_rosbag2_camera_is_a_folder_with_a_namespace(tmp_path):
    root = _rosbag2_session(tmp_path / "s", namespace="/rig/table")
    entry = read_session(root).streams["camera/table"]
    assert entry.kind == "realsense_rosbag2" and entry.namespace == "/rig/table"
    first = session_checksum(read_session(root))
    (root / "cameras" / "table" / "metadata.yaml").write_text("other")
    assert session_checksum(read_session(root)) != first  # the folder's files count


def test_rosbag2_faults(tmp_path):
    root = _rosbag2_session(tmp_path / "a", path="cameras/wrist.bag")
    assert (
        _error(root) == "session.json: streams.camera/table.path: folder 'cameras/wrist.bag' does not exist"
    )
    root = _rosbag2_session(tmp_path / "b", namespace="camera")
    assert _error(root).startswith("session.json: streams.camera/table.namespace: 'camera' does not match")
    root = _make_session(tmp_path / "c")
    document = json.loads((root / "session.json").read_text())
    document["streams"]["camera/wrist"]["namespace"] = "/camera/camera"
    (root / "session.json").write_text(json.dumps(document))
    assert _error(root) == (
        "session.json: streams.camera/wrist.namespace: given, expected only for a realsense_rosbag2 stream"
    )


def _device_rosbag2_session(root: Path, **entry) -> Path:
    return _rosbag2_session(root, "robot", "robot_rosbag2", "robot", **entry)


def test_robot_rosbag2_is_a_folder_with_renamed_topics(tmp_path):
    root = _device_rosbag2_session(tmp_path / "s", topics={"joint_states": "/arm/joint_states"})
    entry = read_session(root).streams["robot"]
    assert entry.kind == "robot_rosbag2" and entry.path.is_dir()
    assert entry.topics == {"joint_states": "/arm/joint_states"}
    assert read_session(_device_rosbag2_session(tmp_path / "t")).streams["robot"].topics == {}


def test_topics_faults(tmp_path):
    root = _device_rosbag2_session(tmp_path / "a", topics={"forces": "/tactile/forces"})
    assert _error(root) == (
        "session.json: streams.robot.topics.forces: not a topic of a robot_rosbag2 stream, "
        "expected 'joint_states' or 'target_ee' or 'target_hand'"
    )
    root = _device_rosbag2_session(tmp_path / "b", topics={"target_ee": "ee pose"})
    assert _error(root).startswith("session.json: streams.robot.topics.target_ee: 'ee pose' does not match")
    root = _device_rosbag2_session(tmp_path / "c", topics={"commands": "/x"})
    assert _error(root).startswith("session.json: streams.robot.topics: 'commands' is not one of")
    root = _make_session(tmp_path / "d")
    document = json.loads((root / "session.json").read_text())
    document["streams"]["robot"]["topics"] = {"joint_states": "/joint_states"}
    (root / "session.json").write_text(json.dumps(document))
    assert _error(root) == (
        "session.json: streams.robot.topics: given, expected only for a robot_rosbag2 or tactile_rosbag2 stream"
    )
    root = _rosbag2_session(tmp_path / "e", "robot", "tactile_rosbag2", "robot")
    assert _error(root) == (
        "session.json: streams.robot.kind: 'tactile_rosbag2' for stream 'robot', "
        "expected 'robot_csv' or 'robot_rosbag2'"
    )
