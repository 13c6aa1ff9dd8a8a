"""Task name -> scripted expert: the one place that lists the paper's tasks."""

from __future__ import annotations

from formats.errors import ConfigError
from transdex.keys import TASKS
from transdex.sim.experts.base import Expert


def make_expert(task: str) -> Expert:
    """A fresh expert for ``task`` (one of ``transdex.keys.TASKS``)."""
    if task == "pour":
        from transdex.sim.experts.pour import PourExpert

        return PourExpert()
    if task == "shake":
        from transdex.sim.experts.shake import ShakeExpert

        return ShakeExpert()
    if task == "rotate":
        from transdex.sim.experts.rotate import RotateExpert

        return RotateExpert()
    raise ConfigError("task", f"{task!r}, expected one of {', '.join(TASKS)}")
