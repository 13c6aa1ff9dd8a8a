"""Task name -> scripted expert: the one place that lists the paper's tasks."""

from __future__ import annotations

from dataclasses import replace

from formats.errors import ConfigError
from transdex.keys import TASKS
from transdex.sim.experts.base import Expert

# Per task, glassware categories none of its expert's episodes hold (closed-loop evaluation on unseen
# objects): a vase to pour from, a bottle's neck to pinch and shake, a beaker to rotate.
UNSEEN_CATEGORIES: dict[str, tuple[str, ...]] = {
    "pour": ("vase",),
    "shake": ("bottle",),
    "rotate": ("beaker",),
}


def make_expert(task: str, categories: tuple[str, ...] | None = None) -> Expert:
    """A fresh expert for ``task`` (one of ``transdex.keys.TASKS``); ``categories`` replaces the
    glassware categories it draws its object from (rotate takes exactly one)."""
    if task == "pour":
        from transdex.sim.experts.pour import PourConfig, PourExpert

        return PourExpert(
            PourConfig() if categories is None else replace(PourConfig(), categories=categories)
        )
    if task == "shake":
        from transdex.sim.experts.shake import ShakeConfig, ShakeExpert

        return ShakeExpert(
            ShakeConfig() if categories is None else replace(ShakeConfig(), categories=categories)
        )
    if task == "rotate":
        from transdex.sim.experts.rotate import RotateConfig, RotateExpert

        if categories is None:
            return RotateExpert()
        if len(categories) != 1:
            raise ConfigError("categories", f"{categories!r} for rotate, expected exactly one category")
        return RotateExpert(replace(RotateConfig(), category=categories[0]))
    raise ConfigError("task", f"{task!r}, expected one of {', '.join(TASKS)}")
