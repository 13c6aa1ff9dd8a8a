"""Factories of tiny real test data (rigs, sessions) shared by the suite; fixtures in conftest.py use them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml

from formats.rig import default_rig_path, scale_cameras
from transdex.models.reconstruction import ReconstructionEncoder
from transdex.models.registry import policy_config
from transdex.sim.experts.base import Command, Outcome, SceneObject
from transdex.sim.glass_body import create_glass_body
from transdex.sim.glassware import sample_glass
from transdex.sim.scene import RigScene, SceneConfig, home_configuration
from transdex.training.policy import PolicyTrainConfig, policy_train_config

SMALL_CAMERA_SCALE = 8  # 640x480 -> 80x60: same optics, 64x fewer pixels to render and convert


def write_small_rig(path: Path) -> Path:
    """The default rig with its cameras scaled down (same field of view), for fast tests."""
    document = scale_cameras(yaml.safe_load(default_rig_path().read_text()), SMALL_CAMERA_SCALE, "transdex-small-cameras")
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


class HoldExpert:
    """A real controller for recorder and converter tests: a water cup on the table, the arm holding
    its home pose and the hand half closed, for ``duration_s``."""

    task = "pour"

    def __init__(self, duration_s: float = 1.0):
        self.duration_s = duration_s
        self.objects: list[SceneObject] = []
        self.scene_config = SceneConfig()

    def setup(self, scene: RigScene, rng: np.random.Generator) -> None:
        q = home_configuration(scene.rig)
        scene.reset_joints(q)
        spec = sample_glass("water_cup", int(rng.integers(0, 10)), 0)
        body = create_glass_body(scene.client, spec, [0.62, float(rng.uniform(-0.05, 0.05)), 0.0])
        self.objects = [SceneObject(body, "glass", True, {"object_id": spec.object_id})]
        self.target = scene.ee_pose()
        self.hand = np.full(16, 0.3)

    def command(self, t_s: float, scene: RigScene) -> Command:
        return Command(self.target, self.hand)

    def observe(self, t_s: float, scene: RigScene) -> None:
        return None

    def outcome(self, scene: RigScene) -> Outcome:
        return Outcome(True, "held", 1.0, {})


def record_hold_session(out: Path, rig: Path, seed: int = 0, seconds: float = 1.0) -> Path:
    """Record a HoldExpert session with the small-camera rig (cameras at 10 Hz)."""
    from transdex.sim.recorder import RecordConfig, record_session

    record_session("pour", out, seed, RecordConfig(camera_rate_hz=10.0), rig, expert=HoldExpert(seconds))
    return out


def tiny_encoder(path: Path) -> Path:
    """A randomly initialised encoder.pt of the tiny TransDex preset's encoder (what pre-training exports)."""
    if not path.exists():
        ReconstructionEncoder(policy_config("transdex", "tiny").encoder).save(path)
    return path


def tiny_run_config(name: str, encoder: Path, total_steps: int = 20, **loop: int) -> PolicyTrainConfig:
    uses_encoder = getattr(policy_config(name, "tiny"), "pretrained_encoder", False)
    config = policy_train_config(name, "tiny", encoder if uses_encoder else None)
    return dataclasses.replace(config, loop=dataclasses.replace(config.loop, total_steps=total_steps, **loop))
