"""Faults injected into recorded sessions, each returning the truth the check should find, and the
exercise expert whose session the extrinsic and clock checks read."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import yaml

from transdex.geometry.transforms import invert_pose, matrix_from_rotvec, pose_matrix, quat_from_matrix
from transdex.sim.experts.base import Command, Outcome
from transdex.sim.scene import RigScene, SceneConfig, home_configuration


class ExerciseExpert:
    """A calibration routine: the arm sways the hand through a few centimetres while every finger flexes
    and spreads, in front of both cameras; nothing on the table, so the physics is cheap."""

    task = "pour"

    def __init__(self, duration_s: float = 2.0):
        self.duration_s = duration_s
        self.objects = []
        self.scene_config = SceneConfig()

    def setup(self, scene: RigScene, rng: np.random.Generator) -> None:
        scene.reset_joints(home_configuration(scene.rig))
        self.home = scene.ee_pose()
        self.phases = rng.uniform(0, 2 * np.pi, 16)
        self.lower = np.array(
            [lo for name, lo, _ in scene.rig.joints if name in scene.rig.hand_action_joints]
        )
        self.upper = np.array(
            [hi for name, _, hi in scene.rig.joints if name in scene.rig.hand_action_joints]
        )

    def command(self, t_s: float, scene: RigScene) -> Command:
        target = self.home.copy()
        target[:3, 3] += 0.04 * np.sin(2 * np.pi * np.array([0.6, 0.9, 0.75]) * t_s)
        wave = 0.5 + 0.4 * np.sin(2 * np.pi * 1.3 * t_s + self.phases)
        return Command(target, self.lower + wave * (self.upper - self.lower) * 0.6)

    def observe(self, t_s: float, scene: RigScene) -> None:
        return None

    def outcome(self, scene: RigScene) -> Outcome:
        return Outcome(True, "exercised", 1.0, {})


def copy_session(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def wrong_extrinsic(
    src: Path, dst: Path, camera: str, shift_m: tuple[float, ...], rotvec_deg: tuple[float, ...]
) -> np.ndarray:
    """The session with ``camera``'s calibration off by ``shift_m`` and ``rotvec_deg`` in its parent frame;
    returns the correction that would undo it (true @ inv(recorded))."""
    copy_session(src, dst)
    document = yaml.safe_load((dst / "rig.yaml").read_text())
    spec = next(c for c in document["cameras"] if c["name"] == camera)
    true = pose_matrix(spec["parent_from_camera"]["xyz"], spec["parent_from_camera"]["quat_xyzw"])
    error = np.eye(4)
    error[:3, :3] = matrix_from_rotvec(np.radians(rotvec_deg))
    error[:3, 3] = shift_m
    recorded = error @ true
    spec["parent_from_camera"] = {
        "xyz": recorded[:3, 3].tolist(),
        "quat_xyzw": quat_from_matrix(recorded[:3, :3]).tolist(),
    }
    (dst / "rig.yaml").write_text(yaml.safe_dump(document, sort_keys=False))
    return true @ invert_pose(recorded)


def late_clock(src: Path, dst: Path, stream: str, late_s: float) -> Path:
    """The session with ``stream``'s clock ``late_s`` late: its manifest offset maps its samples later."""
    copy_session(src, dst)
    document = json.loads((dst / "session.json").read_text())
    document["streams"][stream]["clock_offset_s"] += late_s
    (dst / "session.json").write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")
    return dst


def pad_on_link(src: Path, dst: Path, pad: str, link: str) -> Path:
    """The session with tactile pad ``pad`` assigned to ``link`` in its rig profile."""
    copy_session(src, dst)
    document = yaml.safe_load((dst / "rig.yaml").read_text())
    next(p for p in document["tactile"]["pads"] if p["name"] == pad)["link"] = link
    (dst / "rig.yaml").write_text(yaml.safe_dump(document, sort_keys=False))
    return dst
