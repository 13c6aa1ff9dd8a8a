"""What `transdex check` reports: findings (a measured value against its threshold) per episode, as one
JSON object or Markdown, and whether anything was flagged."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CHECKS = ("extrinsics", "timing", "tactile", "observation", "streams")  # report order


@dataclass(frozen=True)
class Finding:
    """One measured quantity of one subject (a camera, a device, a pad, a stream)."""

    check: str  # one of CHECKS
    subject: str  # e.g. "camera/wrist", "glove", "pad index_tip"
    metric: str  # what ``value`` is, with its unit, e.g. "median_mm"
    value: float | None  # None: not measurable here (``note`` says why)
    threshold: float | None  # the limit it is held to; None: reported only
    flagged: bool
    estimate: dict[str, Any] = field(default_factory=dict)  # what would fix it (a correction, an offset)
    note: str = ""


@dataclass(frozen=True)
class EpisodeReport:
    """The findings of one session (or dataset episode), and its worst frames (session seconds)."""

    name: str
    kind: str  # "session" or "dataset episode"
    findings: list[Finding]
    worst_frames: dict[str, list[float]] = field(default_factory=dict)  # check subject -> frame times

    @property
    def flagged(self) -> list[Finding]:
        return [f for f in self.findings if f.flagged]


@dataclass(frozen=True)
class CheckReport:
    """Every episode of the checked path."""

    path: Path
    episodes: list[EpisodeReport]
    wall_s: float
    recording_s: float  # seconds of recording checked

    @property
    def flagged(self) -> int:
        return sum(len(e.flagged) for e in self.episodes)

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "flagged": self.flagged,
            "wall_s": self.wall_s,
            "recording_s": self.recording_s,
            "episodes": [dataclasses.asdict(e) for e in self.episodes],
        }

    def to_markdown(self) -> str:
        """The report as a Markdown page: per episode a table of findings, flagged ones marked."""
        lines = [f"# transdex check: {self.path.name}", ""]
        verdict = f"**{self.flagged} flagged**" if self.flagged else "**clean**"
        lines += [f"{len(self.episodes)} episode(s), {self.recording_s:.1f} s of recording: {verdict}.", ""]
        for episode in self.episodes:
            lines += [f"## {episode.kind} {episode.name}", ""]
            lines += [
                "| check | subject | metric | value | threshold | | estimate |",
                "|---|---|---|---|---|---|---|",
            ]
            order = {name: i for i, name in enumerate(CHECKS)}
            for f in sorted(episode.findings, key=lambda f: order[f.check]):
                mark = "**FLAGGED**" if f.flagged else "ok"
                estimate = ", ".join(f"{k} {_number(v)}" for k, v in f.estimate.items())
                if f.note:
                    estimate = f"{estimate} ({f.note})" if estimate else f.note
                lines.append(
                    f"| {f.check} | {f.subject} | {f.metric} | {_number(f.value)} | {_number(f.threshold)} "
                    f"| {mark} | {estimate} |"
                )
            if episode.worst_frames:
                lines.append("")
                for subject, times in episode.worst_frames.items():
                    lines.append(f"- worst frames of {subject}: " + ", ".join(f"{t:.2f} s" for t in times))
            lines.append("")
        return "\n".join(lines)


def _number(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_number(v) for v in value) + "]"
    return str(value)
