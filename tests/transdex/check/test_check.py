"""`transdex check` on simulated sessions: clean ones pass, and each injected fault is flagged with an
estimate within the stated tolerance of the truth the injection knows."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import TEST_CONFIG
from faults import late_clock, pad_on_link, wrong_extrinsic
from typer.testing import CliRunner

from formats.session import read_session
from transdex.check.contact import check_contact
from transdex.check.extrinsics import check_extrinsics
from transdex.check.frames import load_frames
from transdex.check.observation import check_observation
from transdex.check.report import Finding
from transdex.check.run import check_path
from transdex.check.timing import check_timing
from transdex.geometry.transforms import invert_pose, pose_matrix, rotvec_from_matrix
from transdex_cli.app import app

EXTRINSIC_TOLERANCE = (3.0, 0.5)  # mm, deg: the fault's estimate against the injected one
# The correction on a clean simulated session is up to ~2 mm / 1.1 deg (the renderer against the FK
# hand's collision shapes), so the absolute estimate is held to more.
ABSOLUTE_TOLERANCE = (5.0, 2.0)
LAG_TOLERANCE_MS = 10.0


def finding(findings: list[Finding], subject: str, metric: str | None = None) -> Finding:
    (found,) = [f for f in findings if f.subject == subject and (metric is None or f.metric == metric)]
    return found


def correction(found: Finding, parent_from_camera: np.ndarray) -> np.ndarray:
    corrected = found.estimate["corrected_parent_from_camera"]
    return pose_matrix(corrected["xyz"], corrected["quat_xyzw"]) @ invert_pose(parent_from_camera)


def error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) of a @ inv(b)."""
    d = a @ invert_pose(b)
    return float(np.linalg.norm(d[:3, 3]) * 1000), float(
        np.degrees(np.linalg.norm(rotvec_from_matrix(d[:3, :3])))
    )


@pytest.fixture(scope="module")
def clean_exercise(exercise_session: Path):
    report, frames = check_path(exercise_session, TEST_CONFIG)
    return report, frames


def test_clean_sessions_pass(clean_exercise, pour_session: Path) -> None:
    report, _ = clean_exercise
    # The exercise touches nothing: its one flag is that no frame has a contact.
    flagged = [(f.subject, f.metric) for f in report.episodes[0].flagged]
    assert flagged == [("tactile", "no_contact_fraction")], report.to_markdown()
    pour, _ = check_path(pour_session, TEST_CONFIG)
    assert pour.flagged == 0, pour.to_markdown()
    checks = {f.check for f in pour.episodes[0].findings}
    assert checks == {"extrinsics", "timing", "tactile", "observation", "streams"}
    document = json.loads(json.dumps(pour.to_dict()))
    assert document["flagged"] == 0 and document["episodes"][0]["kind"] == "session"


def test_wrist_extrinsic_off_2cm_3deg(clean_exercise, exercise_session: Path, tmp_path: Path) -> None:
    truth = wrong_extrinsic(exercise_session, tmp_path / "s", "wrist", (0.02, 0.0, 0.0), (0.0, 0.0, 3.0))
    frames = load_frames(read_session(tmp_path / "s"), TEST_CONFIG)
    findings, _ = check_extrinsics(frames)
    found = finding(findings, "camera/wrist")
    assert (
        found.flagged
        and found.value - found.estimate["corrected_median_mm"] > 2 * TEST_CONFIG.extrinsic_gain_mm
    )
    recorded = frames.cameras["wrist"].spec.parent_from_camera.matrix()
    estimate = correction(found, recorded)
    clean_report, clean_frames = clean_exercise
    clean = correction(
        finding(clean_report.episodes[0].findings, "camera/wrist", "median_mm"),
        clean_frames.cameras["wrist"].spec.parent_from_camera.matrix(),
    )
    # What the fault changed: the faulty session's correction against the clean one's.
    fault_mm, fault_deg = error(estimate @ invert_pose(clean), truth)
    assert fault_mm < EXTRINSIC_TOLERANCE[0] and fault_deg < EXTRINSIC_TOLERANCE[1]
    absolute_mm, absolute_deg = error(estimate, truth)
    assert absolute_mm < ABSOLUTE_TOLERANCE[0] and absolute_deg < ABSOLUTE_TOLERANCE[1]
    assert not finding(findings, "camera/table").flagged


def test_glove_clock_80ms_late(exercise_session: Path, tmp_path: Path) -> None:
    frames = load_frames(
        read_session(late_clock(exercise_session, tmp_path / "s", "glove", 0.08)), TEST_CONFIG
    )
    findings = check_timing(frames)
    glove = finding(findings, "glove")
    assert glove.flagged and abs(glove.value - 80.0) < LAG_TOLERANCE_MS
    assert glove.estimate["clock_offset_s_change"] == pytest.approx(-0.08, abs=LAG_TOLERANCE_MS / 1000)
    mocap = finding(findings, "mocap")
    assert not mocap.flagged and abs(mocap.value) < LAG_TOLERANCE_MS


def test_pad_on_the_wrong_link(pour_session: Path, tmp_path: Path) -> None:
    # The index fingertip's pad written onto the arm's flange link, a copy-and-paste slip in a rig file.
    session = pad_on_link(pour_session, tmp_path / "s", "index_tip", "lbr_iiwa_link_7")
    findings, worst = check_contact(load_frames(read_session(session), TEST_CONFIG))
    flagged = [f.subject for f in findings if f.flagged]
    assert flagged == ["pad index_tip"] and worst["pad index_tip"]


def test_severe_transparent_corruption(pour_session: Path, severe_pour_session: Path) -> None:
    def valid_depth(session: Path) -> dict[str, Finding]:
        findings, _ = check_observation(load_frames(read_session(session), TEST_CONFIG))
        return {f.subject: f for f in findings if f.metric == "object_valid_depth"}

    clean, severe = valid_depth(pour_session), valid_depth(severe_pour_session)
    assert not any(f.flagged for f in clean.values())
    assert all(f.flagged for f in severe.values()), severe
    assert all(severe[c].value < clean[c].value / 3 for c in clean)


def test_dataset_episodes(hold_dataset: Path) -> None:
    report, frames = check_path(hold_dataset, TEST_CONFIG)
    assert frames is None and len(report.episodes) == 2
    assert {f.subject for f in report.episodes[0].findings} >= {"glove", "mocap", "tactile", "dataset clock"}
    assert finding(report.episodes[0].findings, "dataset clock").value == 0.0


def test_cli_strict_json_markdown_and_view(pour_session: Path, tmp_path: Path) -> None:
    session = pad_on_link(pour_session, tmp_path / "s", "index_tip", "lbr_iiwa_link_7")
    runner = CliRunner()
    args = [
        "check",
        str(session),
        "--set",
        "frames=4",
        "--set",
        "max_lag_ms=50",
        "--set",
        "convert.depth_stride=3",
    ]
    result = runner.invoke(
        app,
        [*args, "--json", "--strict", "--markdown", str(tmp_path / "r.md"), "--rrd", str(tmp_path / "w.rrd")],
    )
    assert result.exit_code == 3, result.output
    document = json.loads(result.stdout)
    assert document["flagged"] >= 1 and (tmp_path / "w.rrd").stat().st_size > 0
    assert "**FLAGGED**" in (tmp_path / "r.md").read_text()
    assert runner.invoke(app, args).exit_code == 0  # without --strict a flag is no failure


def test_cli_bad_inputs_are_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    (tmp_path / "x.txt").write_text("")
    result = runner.invoke(app, ["check", str(tmp_path / "x.txt")])
    assert result.exit_code == 1 and result.stderr.strip().count("\n") == 0
    assert "not a session folder or a dataset zarr" in result.stderr
    result = runner.invoke(app, ["check", str(tmp_path), "--set", "frames=1"])
    assert result.exit_code == 1 and "frames: 1, expected >= 2" in result.stderr


def test_cli_view_needs_a_session(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["check", str(tmp_path), "--rrd", str(tmp_path / "w.rrd")])
    assert result.exit_code == 2 and "needs a session folder" in result.output
    assert not (tmp_path / "w.rrd").exists()
