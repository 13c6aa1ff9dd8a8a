"""The recorder writes sessions that our own readers accept, deterministically."""

from __future__ import annotations

import hashlib
from pathlib import Path

from factories import record_hold_session

from transdex.inspection import inspect_session


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_session_is_valid_and_has_every_stream(hold_session: Path):
    report = inspect_session(hold_session)
    names = {s.name for s in report.streams}
    assert names == {"robot", "glove", "mocap", "tactile", "camera/wrist", "camera/table"}
    rates = {s.name: s.rate_hz for s in report.streams}
    assert (
        abs(rates["robot"] - 100) < 3
        and abs(rates["tactile"] - 30) < 2
        and abs(rates["camera/table"] - 10) < 1
    )
    assert report.facts["success"] is True


def test_same_seed_same_bytes(tmp_path: Path, small_rig: Path, hold_session: Path):
    again = record_hold_session(tmp_path / "again", small_rig)
    assert _digest(again) == _digest(hold_session)


def test_other_seed_other_session(tmp_path: Path, small_rig: Path, hold_session: Path):
    other = record_hold_session(tmp_path / "other", small_rig, seed=1)
    assert _digest(other)["robot.csv"] != _digest(hold_session)["robot.csv"]


def test_dart_perturbation_pushes_the_robot_and_records_the_experts_command(tmp_path: Path, small_rig: Path):
    """With recoveries on, the arm is pushed ~1 cm off the (constant) commanded pose while the robot log keeps
    the expert's command; without, the arm holds it."""
    import numpy as np
    from factories import HoldExpert

    from formats.rig import read_rig
    from formats.robot_csv import read_robot_csv
    from transdex.robot.assembly import RobotModel
    from transdex.sim.perturbation import PerturbationConfig
    from transdex.sim.recorder import RecordConfig, record_session

    rig = read_rig(small_rig)
    model = RobotModel.from_rig(rig)
    offsets = {}
    for name, perturbation in (
        ("still", None),
        ("pushed", PerturbationConfig(position_std_m=0.01, time_constant_s=0.3)),
    ):
        record_session(
            "pour",
            tmp_path / name,
            0,
            RecordConfig(camera_rate_hz=5.0, perturbation=perturbation),
            small_rig,
            expert=HoldExpert(2.0),
        )
        log = read_robot_csv(tmp_path / name / "robot.csv", rig.joint_names, rig.hand_action_joints)
        assert np.ptp(log.target_ee, axis=0).max() < 1e-9  # the expert's own constant command
        reached = model.link_pose(log.joint_positions, rig.ee_link)[:, :3, 3]
        offsets[name] = np.linalg.norm(reached - log.target_ee[:, :3], axis=1)[
            len(reached) // 4 :
        ]  # after settling
    assert np.median(offsets["still"]) < 0.002
    assert 0.004 < np.median(offsets["pushed"]) < 0.03


def test_time_limit_records_past_the_experts_duration(tmp_path: Path, small_rig: Path):
    """``time_limit`` 1.5 records half the expert's duration again, so a demonstration covers a closed-loop
    episode's default length; the first second is the same session."""
    import numpy as np

    from formats.rig import read_rig
    from formats.robot_csv import read_robot_csv

    rig = read_rig(small_rig)
    logs = {
        limit: read_robot_csv(
            record_hold_session(tmp_path / str(limit), small_rig, seconds=1.0, time_limit=limit)
            / "robot.csv",
            rig.joint_names,
            rig.hand_action_joints,
        )
        for limit in (1.0, 1.5)
    }
    spans = {limit: np.ptp(log.t_s) for limit, log in logs.items()}
    assert 0.95 < spans[1.0] < 1.0 and 1.45 < spans[1.5] < 1.5
    n = len(logs[1.0].t_s)
    np.testing.assert_array_equal(logs[1.5].joint_positions[: n // 2], logs[1.0].joint_positions[: n // 2])
