"""Tests of formats/motive_csv.py: the two real exports, hand-written fixtures, round trips and every fault."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from formats.errors import FormatError
from formats.motive_csv import MotiveTake, RigidBodyTrack, read_motive_csv, write_motive_csv

FIXTURES = Path(__file__).parent / "fixtures"
# Copies of shared/fixtures/real-motive (unmodified exports, licences beside them).
REAL = FIXTURES / "real-motive"
CMU_121 = REAL / "cmu_hmv_s16_sample_take.csv"
AOPY_123 = REAL / "aopy_take_2021-04-06_v1.23.csv"
HAND_122 = FIXTURES / "motive_v122_mm.csv"


def fault(tmp_path: Path, text: str) -> str:
    path = tmp_path / "take.csv"
    path.write_bytes(text.encode())
    with pytest.raises(FormatError) as error:
        read_motive_csv(path)
    return str(error.value)


def hand_text() -> str:
    return HAND_122.read_bytes().decode()


def assert_same_take(a: MotiveTake, b: MotiveTake) -> None:
    assert (a.take_name, a.capture_frame_rate, a.export_frame_rate, a.capture_start_time, a.total_frames) == (
        b.take_name,
        b.capture_frame_rate,
        b.export_frame_rate,
        b.capture_start_time,
        b.total_frames,
    )
    assert np.array_equal(a.frame, b.frame) and a.t_s.tobytes() == b.t_s.tobytes()
    assert list(a.rigid_bodies) == list(b.rigid_bodies)
    for name, body in a.rigid_bodies.items():
        other = b.rigid_bodies[name]
        assert body.id == other.id
        assert np.array_equal(body.position_m, other.position_m, equal_nan=True)
        assert np.array_equal(body.quat_xyzw, other.quat_xyzw, equal_nan=True)
        assert (body.mean_marker_error is None) == (other.mean_marker_error is None)
        if body.mean_marker_error is not None:
            assert np.array_equal(body.mean_marker_error, other.mean_marker_error, equal_nan=True)
    for group in ("markers", "rigid_body_markers"):
        mine, theirs = getattr(a, group), getattr(b, group)
        assert list(mine) == list(theirs)
        assert all(np.array_equal(mine[k], theirs[k], equal_nan=True) for k in mine)


def test_reads_real_121_export() -> None:
    take = read_motive_csv(CMU_121)
    assert (
        take.format_version == "1.21" and take.length_units == "Meters" and take.rotation_type == "Quaternion"
    )
    assert take.capture_start_time == "2016-01-05 03.49.50.755 PM"
    assert take.capture_frame_rate == 120.0 and take.total_frames == 250
    assert len(take.frame) == 250 and take.t_s[1] == 0.008333 and take.t_s[-1] == 2.075
    body = take.rigid_bodies["Rigid Body 1"]
    assert body.id == "CF5107FCB3ED11E565670A50E6808782"
    assert body.position_m.shape == (250, 3) and body.quat_xyzw.shape == (250, 4)
    assert body.quat_xyzw[0].tolist() == [0.000035, 0.000016, -0.000030, -1.0]
    assert body.mean_marker_error is not None and body.mean_marker_error[0] == 0.000004
    assert len(take.markers) == 9 and list(take.rigid_body_markers) == [
        "Rigid Body 1_1",
        "Rigid Body 1_2",
        "Rigid Body 1_3",
    ]
    blank = [name for name, xyz in take.markers.items() if np.isnan(xyz).all()]
    assert blank == ["Unlabeled:105", "Unlabeled:107", "Unlabeled:106"]
    assert take.markers["Rigid Body 1:Marker1"][0].tolist() == [0.009933, 0.019160, 0.009812]


def test_reads_real_123_export() -> None:
    take = read_motive_csv(AOPY_123)
    assert take.format_version == "1.23" and take.length_units == "Meters"
    assert (
        take.take_name == "Take 2021-04-06 11_47_54 (1312)"
        and take.capture_start_time == "2021-04-06 11.47.50.410 AM"
    )
    assert len(take.frame) == 23480 == take.total_frames and take.export_frame_rate == 240.0
    assert take.markers == {} and list(take.rigid_bodies) == ["RigidBody"]
    body = take.rigid_bodies["RigidBody"]
    assert body.id == "A466034D970711EB249496FBED4C76AE" and body.mean_marker_error is None
    occluded = np.isnan(body.position_m).all(axis=1)
    assert occluded.sum() == 1478
    assert np.array_equal(occluded, np.isnan(body.quat_xyzw).all(axis=1))
    assert not np.isnan(body.position_m[~occluded]).any()
    assert body.quat_xyzw[0].tolist() == [-0.138095, -0.282191, -0.115996, -0.942254]
    assert body.position_m[-1].tolist() == [-0.027352, 0.702598, 0.192837]


def test_reads_hand_written_122_in_millimeters() -> None:
    take = read_motive_csv(HAND_122)
    assert take.format_version == "1.22" and take.length_units == "Millimeters"
    assert take.frame.tolist() == [10, 11, 12]
    hand, cup = take.rigid_bodies["Hand Base"], take.rigid_bodies["obj:cup 2"]
    assert hand.id == "1" and cup.id == "7F00AB12"
    np.testing.assert_allclose(hand.position_m[0], [0.1005, -0.02, 0.35025], rtol=1e-15)
    assert np.isnan(cup.position_m[1]).all() and np.isnan(cup.quat_xyzw[1]).all()
    assert not np.isnan(cup.position_m[[0, 2]]).any()
    marker = take.markers["Unlabeled:2001"]
    np.testing.assert_allclose(marker[0], [0.001, 0.002, 0.003], rtol=1e-15)
    assert np.isnan(marker[2]).all()


def test_reads_hand_written_124_with_timecode_in_centimeters() -> None:
    take = read_motive_csv(FIXTURES / "motive_v124_timecode_cm.csv")
    assert take.format_version == "1.24" and take.length_units == "Centimeters"
    wrist = take.rigid_bodies["Wrist"]
    np.testing.assert_allclose(wrist.position_m[1], [0.121, 0.035, -0.0725], rtol=1e-15)
    np.testing.assert_allclose(wrist.mean_marker_error, [0.00012, 0.00014], rtol=1e-15)
    assert take.t_s.tolist() == [0.0, 0.01]


@pytest.mark.parametrize(
    "source", [CMU_121, AOPY_123, HAND_122], ids=["real-1.21", "real-1.23", "hand-1.22-mm"]
)
def test_round_trip_through_123(tmp_path: Path, source: Path) -> None:
    take = read_motive_csv(source)
    write_motive_csv(tmp_path / "out.csv", take)
    raw = (tmp_path / "out.csv").read_bytes()
    assert raw.startswith(b"Format Version,1.23,") and raw.count(b"\n") == raw.count(b"\r\n")
    back = read_motive_csv(tmp_path / "out.csv")
    assert back.format_version == "1.23" and back.length_units == "Meters"
    assert_same_take(take, back)


def test_writer_rejects_wrong_shape(tmp_path: Path) -> None:
    take = read_motive_csv(HAND_122)
    hand = take.rigid_bodies["Hand Base"]
    bad = RigidBodyTrack(hand.name, hand.id, hand.position_m[:, :2], hand.quat_xyzw, None)
    broken = MotiveTake(**{**take.__dict__, "rigid_bodies": {"Hand Base": bad}})
    with pytest.raises(FormatError) as error:
        write_motive_csv(tmp_path / "out.csv", broken)
    assert str(error.value) == "out.csv: Hand Base.position_m: shape (3, 2), expected (3, 3)"


def test_rejects_empty_file(tmp_path: Path) -> None:
    assert fault(tmp_path, "") == "take.csv: file is empty, expected a header and at least one row"


def test_rejects_file_ending_in_header(tmp_path: Path) -> None:
    text = "\r\n".join(hand_text().split("\r\n")[:4])
    assert (
        fault(tmp_path, text)
        == "take.csv: line 5: file ends inside the header, expected 7 header lines, then frames"
    )


def test_rejects_truncated_last_line(tmp_path: Path) -> None:
    text = hand_text()[:-60]
    assert (
        fault(tmp_path, text)
        == "take.csv: line 10: 11 fields (file truncated in its last line), expected 19 fields as in the header"
    )


def test_reads_a_take_with_lost_last_lines_and_warns_with_both_counts(tmp_path: Path, caplog) -> None:
    (tmp_path / "take.csv").write_text("\r\n".join(hand_text().split("\r\n")[:9]) + "\r\n", newline="")
    take = read_motive_csv(tmp_path / "take.csv")
    warning = 'take.csv: line 1, "Total Exported Frames": 3 but the file has 2 frame lines; read the 2'
    assert len(take.t_s) == 2 and take.warnings == (warning,)
    assert warning in caplog.text


def test_rejects_unknown_version(tmp_path: Path) -> None:
    text = hand_text().replace("Format Version,1.22", "Format Version,1.30")
    assert (
        fault(tmp_path, text)
        == 'take.csv: line 1, "Format Version": format version "1.30" is not supported, expected one of "1.21", "1.22", "1.23", "1.24"'
    )


def test_rejects_not_a_motive_header(tmp_path: Path) -> None:
    text = "time_s,q.a\r\n" * 9
    assert (
        fault(tmp_path, text)
        == 'take.csv: line 1: missing key "Format Version", expected a Motive CSV export header'
    )


def test_rejects_euler_rotation(tmp_path: Path) -> None:
    text = hand_text().replace("Rotation Type,Quaternion", "Rotation Type,XYZ")
    assert (
        fault(tmp_path, text)
        == 'take.csv: line 1, "Rotation Type": rotation type "XYZ" is not supported, expected Quaternion (re-export with Rotation Type "Quaternion")'
    )


def test_rejects_unknown_units(tmp_path: Path) -> None:
    text = hand_text().replace("Length Units,Millimeters", "Length Units,Inches")
    assert (
        fault(tmp_path, text)
        == 'take.csv: line 1, "Length Units": length units "Inches" is not supported, expected one of "Meters", "Centimeters", "Millimeters"'
    )


def test_rejects_time_going_back(tmp_path: Path) -> None:
    text = hand_text().replace("12,0.100000,", "12,0.090000,")
    assert (
        fault(tmp_path, text)
        == 'take.csv: line 10, "Time (Seconds)": 0.09 after 0.091667, expected increasing time'
    )


def test_rejects_duplicated_time(tmp_path: Path) -> None:
    text = hand_text().replace("12,0.100000,", "12,0.091667,")
    assert (
        fault(tmp_path, text)
        == 'take.csv: line 10, "Time (Seconds)": 0.091667 after 0.091667, expected increasing time'
    )


def test_rejects_repeated_frame_number(tmp_path: Path) -> None:
    text = hand_text().replace("12,0.100000,", "11,0.100000,")
    assert (
        fault(tmp_path, text) == 'take.csv: line 10, "Frame": 11 after 11, expected increasing frame numbers'
    )


def test_rejects_blank_time(tmp_path: Path) -> None:
    text = hand_text().replace("12,0.100000,", "12,,")
    assert fault(tmp_path, text) == 'take.csv: line 10, "Time (Seconds)": nan, expected a finite number'


@pytest.mark.parametrize("cell", ["nan", "inf"])
def test_rejects_written_non_finite(tmp_path: Path, cell: str) -> None:
    text = hand_text().replace("100.600000", cell)
    assert (
        fault(tmp_path, text) == f'take.csv: line 9, "Hand Base Position X": {cell}, expected a finite number'
    )


def test_rejects_missing_quaternion_column(tmp_path: Path) -> None:
    lines = hand_text().split("\r\n")
    cut = [
        ",".join(line.split(",")[:5] + line.split(",")[6:]) if 2 <= i < len(lines) - 1 else line
        for i, line in enumerate(lines)
    ]
    assert (
        fault(tmp_path, "\r\n".join(cut))
        == 'take.csv: line 4, "Hand Base": missing column Rotation W, expected a complete Rigid Body'
    )


def test_rejects_unsupported_asset_type(tmp_path: Path) -> None:
    text = hand_text().replace(",Marker,Marker,Marker", ",Bone,Bone,Bone")
    assert (
        fault(tmp_path, text)
        == 'take.csv: line 3, column 17: asset type "Bone" is not supported, expected "Rigid Body", "Rigid Body Marker" or "Marker"'
    )
