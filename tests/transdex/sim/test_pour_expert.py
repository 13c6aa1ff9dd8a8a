"""The pour expert: one seed pours, and the success criterion rejects what the paper calls a failure."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from formats.errors import ConfigError
from formats.rig import load_default_rig
from transdex.sim.experts.base import Command
from transdex.sim.experts.pour import PourConfig, PourExpert, inside_container, sample_target
from transdex.sim.glassware import rim_height
from transdex.sim.recorder import evaluate_expert, expert_rng
from transdex.sim.rollout import run
from transdex.sim.scene import RigScene

SEED = 0  # succeeds: every particle in the measuring cup


class _OpensHandBeforeTilting:
    """The expert's commands, except that the hand opens once the glass is lifted."""

    def __init__(self, expert: PourExpert):
        self.expert = expert

    def command(self, t_s: float, scene: RigScene) -> Command:
        command = self.expert.command(t_s, scene)
        if t_s < self.expert.phase_end["lift"]:
            return command
        return Command(command.base_from_ee, np.asarray(self.expert.config.hand_open))

    def observe(self, t_s: float, scene: RigScene) -> None:
        self.expert.observe(t_s, scene)


def test_inside_container_counts_only_the_cavity() -> None:
    spec = sample_target(np.random.default_rng(0), PourExpert().config, 0)
    pose = np.eye(4)
    pose[:3, 3] = [0.6, 0.2, 0.0]
    radius, rim = spec.outer_profile[-1]
    points = np.array(
        [
            [0.6, 0.2, 0.5 * rim],  # centre of the cavity
            [0.6 + radius + 0.01, 0.2, 0.5 * rim],  # beside the cup
            [0.6, 0.2, rim + 0.01],  # above the rim
            [0.6, 0.2, 0.5 * spec.cavity_floor_m],  # inside the floor
        ]
    )
    assert inside_container(spec, pose, points).tolist() == [True, False, False, False]


def test_glasses_are_tall_enough_to_grip_below_the_rim() -> None:
    for seed in range(4):
        expert = PourExpert()
        with RigScene(load_default_rig()) as scene:
            expert.setup(scene, expert_rng(seed))
        assert rim_height(expert.spec) >= expert.config.min_rim_height_m
    with RigScene(load_default_rig()) as scene, pytest.raises(ConfigError, match="min_rim_height_m"):
        PourExpert(replace(PourConfig(), min_rim_height_m=1.0)).setup(scene, expert_rng(0))


def test_pour_seed_succeeds() -> None:
    outcome = evaluate_expert("pour", SEED)
    assert outcome.success, outcome
    assert outcome.reason == "poured"
    assert outcome.metrics["poured_fraction"] >= 0.6
    assert outcome.metrics["max_slip_m"] <= 0.03


def test_opening_the_hand_before_tilting_is_a_drop() -> None:
    expert = PourExpert()
    with RigScene(load_default_rig()) as scene:
        expert.setup(scene, expert_rng(SEED))
        run(scene, _OpensHandBeforeTilting(expert), expert.phase_end["tilt"])
        outcome = expert.outcome(scene)
    assert not outcome.success
    assert outcome.reason == "dropped"
    assert outcome.metrics["poured_fraction"] < 0.6
