"""Tests of transdex/viz/session_view.py on a tiny session written by the project's own writers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from factories import rrd_verify
from viz_factories import CLOCK_OFFSET_S, entity_paths, read_column, write_session

from formats.errors import FormatError
from formats.rig import load_default_rig
from transdex.viz.session_view import write_session_view


def test_every_stream_is_logged_and_the_file_verifies(session_dir, tmp_path):
    out = write_session_view(session_dir, tmp_path / "session.rrd")
    result = rrd_verify(out)
    assert result.returncode == 0, result.stderr
    assert "1 file verified without error" in result.stdout + result.stderr
    paths = entity_paths(out)
    rig = load_default_rig()
    expected = {
        "/world/robot/palm",
        "/world/robot/lbr_iiwa_link_7",
        "/world/robot/index_distal/collision_0",
        "/world/camera/wrist",
        "/world/camera/wrist/depth",
        "/world/camera/table/color",
        "/world/mocap/RightWrist",
        "/world/mocap/trail",
        "/series/glove",
        "/series/joint_positions",
        "/series/hand_targets",
        "/series/target_ee",
        "/series/tactile_total_force",
    }
    expected |= {f"/tactile/{pad.name}" for pad in rig.tactile.pads}
    assert expected <= paths


def test_images_are_on_their_own_session_clock(session_dir, tmp_path):
    out = write_session_view(session_dir, tmp_path / "session.rrd")
    times_ns = read_column(out, "world/camera/table/depth", "session_time")
    expected = [round((i / 30.0 + CLOCK_OFFSET_S["camera/table"]) * 1e9) for i in range(3)]
    assert np.allclose(times_ns, expected, atol=2)
    # The wrist camera moves with the robot's FK: one pose per robot step; the table camera is static.
    assert len(read_column(out, "world/camera/wrist", "Transform3D:translation")) == 20
    assert len(read_column(out, "world/camera/table", "Transform3D:translation", static=True)) == 1


def test_occluded_mocap_frames_are_gaps(session_dir, tmp_path):
    out = write_session_view(session_dir, tmp_path / "session.rrd")
    axes = read_column(out, "world/mocap/RightWrist", "TransformAxes3D:axis_length")
    assert [length == [0.0] for length in axes] == [4 <= i < 7 for i in range(12)]
    assert len(read_column(out, "world/mocap/RightWrist", "Transform3D:translation")) == 9
    strips = read_column(out, "world/mocap/trail", "LineStrips3D:strips", static=True)[0]
    assert [len(strip) for strip in strips] == [4, 5]


def test_same_session_gives_the_same_recording_id(tmp_path):
    from rerun.chunk import RrdReader

    first = write_session_view(write_session(tmp_path / "a"), tmp_path / "a.rrd")
    second = write_session_view(write_session(tmp_path / "b"), tmp_path / "b.rrd")
    ids = [RrdReader(path).recordings()[0].recording_id for path in (first, second)]
    assert ids[0] == ids[1]
    other = write_session_view(write_session(tmp_path / "c", seed=1), tmp_path / "c.rrd")
    assert RrdReader(other).recordings()[0].recording_id != ids[0]


def test_a_camera_missing_from_the_rig_is_one_line_error(session_dir, tmp_path):
    manifest = session_dir / "session.json"
    document = json.loads(manifest.read_text())
    document["streams"]["camera/side"] = document["streams"]["camera/table"]
    manifest.write_text(json.dumps(document))
    with pytest.raises(FormatError) as info:
        write_session_view(session_dir, tmp_path / "session.rrd")
    assert str(info.value) == (
        "session.json: streams.camera/side: camera 'side' is not in the rig, "
        "expected one of ['wrist', 'table']"
    )
    assert not (tmp_path / "session.rrd").exists()


def test_not_a_session_folder(tmp_path):
    with pytest.raises(FormatError, match=r"^nowhere: not a folder, expected a session folder$"):
        write_session_view(tmp_path / "nowhere", tmp_path / "session.rrd")
