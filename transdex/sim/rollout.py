"""The control loop of the simulated rig: physics steps, control ticks at the robot's rate, and
per-step hooks (sensors, recorders) that sample on their own schedules."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from transdex.sim.experts.base import Command
from transdex.sim.scene import RigScene

Hook = Callable[[float, RigScene, Command], None]  # (session time s, scene, latest command)


class Controller(Protocol):
    """Anything that commands the rig: a scripted expert or a learned policy."""

    def command(self, t_s: float, scene: RigScene) -> Command: ...

    def observe(self, t_s: float, scene: RigScene) -> None: ...


def run(
    scene: RigScene,
    controller: Controller,
    duration_s: float,
    hooks: Sequence[Hook] = (),
    progress: Callable[[float], None] | None = None,
) -> int:
    """Simulate ``duration_s`` seconds; return the number of physics steps.

    At every control tick (``rig.robot_rate_hz``) the controller's EE target goes through IK to arm
    joint targets; hooks run after every physics step with the latest command.
    """
    dt = scene.config.time_step_s
    control_period = 1.0 / scene.rig.robot_rate_hz
    steps = int(round(duration_s / dt))
    steps_per_second = max(1, int(round(1.0 / dt)))  # progress once per simulated second
    next_control = 0.0
    command: Command | None = None
    for step in range(steps):
        t = step * dt
        ticked = command is None or t + 1e-9 >= next_control
        if ticked:
            command = controller.command(t, scene)
            scene.command_joints(scene.arm_ik(command.base_from_ee), command.hand_q)
            next_control += control_period
        scene.step()
        t_after = (step + 1) * dt
        if ticked:
            controller.observe(t_after, scene)
        for hook in hooks:
            hook(t_after, scene, command)
        if progress is not None and step % steps_per_second == 0:
            progress(t_after)
    return steps
