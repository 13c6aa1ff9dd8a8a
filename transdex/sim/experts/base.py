"""What every scripted expert provides: scene set-up, a command per control tick, and an outcome
judged by the paper's success criteria."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from transdex.sim.scene import RigScene, SceneConfig


@dataclass(frozen=True)
class Command:
    """One control tick: the arm action as an EE pose target (4, 4, base frame) and the hand action
    (16,) joint targets in rad, in the rig's hand-action order."""

    base_from_ee: npt.NDArray[np.float64]
    hand_q: npt.NDArray[np.float64]


@dataclass(frozen=True)
class Outcome:
    """Whether the episode met the task's criteria; ``reason`` names the failure mode when it did not
    (dropped, knocked_over, never_grasped, spilled, too_small, timeout) and ``metrics`` holds the numbers."""

    success: bool
    reason: str
    score: float  # 1, 0, or the paper's 0.5 for a half success (shaking with too small an amplitude)
    metrics: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class SceneObject:
    """A body the expert put in the scene, with what a session manifest records of it."""

    body: int
    role: str  # e.g. "glass", "target"
    transparent: bool
    description: dict[str, Any]


def objects_source(objects: list[SceneObject]) -> dict[str, Any]:
    """What a session manifest's ``source`` records of the objects: ``<role>_<key>`` per description entry."""
    return {f"{o.role}_{k}": v for o in objects for k, v in o.description.items()}


class Expert(Protocol):
    """A scripted teleoperator. ``setup`` draws the randomised object, pose and timing from ``rng``."""

    task: str
    duration_s: float
    objects: list[SceneObject]
    scene_config: SceneConfig  # the physics the expert was tuned in (a lab's hand has its own grip limits)

    def setup(self, scene: RigScene, rng: np.random.Generator) -> None: ...

    def command(self, t_s: float, scene: RigScene) -> Command: ...

    def observe(self, t_s: float, scene: RigScene) -> None:
        """Called after every control tick, to track what the outcome needs (angles, drops)."""
        ...

    def outcome(self, scene: RigScene) -> Outcome: ...
