"""Demonstrations with recoveries (DART, Laskey et al. 2017), a simulation-only aid.

While a session records, the commands the simulated robot executes are pushed off the expert's by a smooth
random offset of the end-effector position (an Ornstein-Uhlenbeck process: standard deviation
``position_std_m``, correlation time ``time_constant_s``), and the session records the expert's own command
as the action. The expert keeps commanding where the task needs the hand, so the data shows, from states off
the demonstrated path, the command that leads back to it: the states a learned policy drifts into. A real
rig cannot do this (its operator would feel the push), so it is for simulated datasets only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formats.errors import ConfigError
from transdex.sim.experts.base import Command, Expert
from transdex.sim.scene import RigScene


@dataclass(frozen=True)
class PerturbationConfig:
    """The offset process: per-axis standard deviation (m) and correlation time (s)."""

    position_std_m: float = 0.01
    time_constant_s: float = 0.5

    def __post_init__(self) -> None:
        if self.position_std_m < 0 or self.time_constant_s <= 0:
            raise ConfigError(
                "perturbation",
                f"std {self.position_std_m} m, time constant {self.time_constant_s} s, expected >= 0 and > 0",
            )


class PerturbedExpert:
    """Runs ``expert`` with its executed commands offset; ``intended`` is the expert's latest own command."""

    def __init__(self, expert: Expert, config: PerturbationConfig, rng: np.random.Generator):
        self.expert, self.config, self.rng = expert, config, rng
        self.offset = np.zeros(3)
        self.last_t: float | None = None
        self.intended: Command | None = None

    def command(self, t_s: float, scene: RigScene) -> Command:
        self.intended = self.expert.command(t_s, scene)
        dt = 0.0 if self.last_t is None else t_s - self.last_t
        self.last_t = t_s
        # Exact OU update over dt: the offset's stationary std stays position_std_m at any control rate.
        keep = np.exp(-dt / self.config.time_constant_s)
        self.offset = keep * self.offset + np.sqrt(
            1.0 - keep * keep
        ) * self.config.position_std_m * self.rng.normal(size=3)
        executed = self.intended.base_from_ee.copy()
        executed[:3, 3] += self.offset
        return Command(executed, self.intended.hand_q)

    def observe(self, t_s: float, scene: RigScene) -> None:
        self.expert.observe(t_s, scene)
