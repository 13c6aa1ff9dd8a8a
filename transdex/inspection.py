"""`transdex inspect`: validate a path and summarise it, dispatching on what the path is.

Sessions, MCAP files and rig profiles are understood here; datasets and corpora add their own
summaries beside these. Every reader validates on the way in, so a path that summarises is valid.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from formats.camera_bag import open_camera_bag
from formats.errors import FormatError
from formats.manus_csv import read_manus_csv
from formats.motive_csv import read_motive_csv
from formats.rig import read_rig
from formats.robot_stream import read_robot_stream
from formats.session import Session, is_session_dir, read_session
from formats.tactile_stream import read_tactile_stream

logger = logging.getLogger(__name__)

GAP_PERIODS = 1.5  # a step longer than this many nominal periods is a gap


@dataclass(frozen=True)
class StreamReport:
    """Summary of one stream on the session clock (s)."""

    name: str
    kind: str
    frames: int
    start_s: float
    end_s: float
    rate_hz: float  # measured: (frames - 1) / duration
    nominal_rate_hz: float
    gaps: list[tuple[float, float]]  # (start, end) of each step longer than GAP_PERIODS periods
    ranges: dict[str, tuple[float, float]]  # name -> (min, max) of finite values
    warnings: tuple[str, ...] = ()  # what its reader read despite a fault, one line each
    jitter_s: float = 0.0  # standard deviation of the steps between samples

    @property
    def dropped(self) -> int:
        """Samples missing in the gaps, at the nominal rate."""
        return sum(max(round((b - a) * self.nominal_rate_hz) - 1, 0) for a, b in self.gaps)

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class InspectReport:
    """What a path is, its scalar facts, and per-stream summaries where it has streams."""

    kind: str
    path: Path
    facts: dict[str, Any]
    streams: list[StreamReport] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "path": str(self.path),
            "facts": self.facts,
            "streams": [
                {
                    "name": s.name,
                    "kind": s.kind,
                    "frames": s.frames,
                    "start_s": s.start_s,
                    "end_s": s.end_s,
                    "duration_s": s.duration_s,
                    "rate_hz": s.rate_hz,
                    "nominal_rate_hz": s.nominal_rate_hz,
                    "gaps": s.gaps,
                    "ranges": s.ranges,
                    "warnings": list(s.warnings),
                    "jitter_s": s.jitter_s,
                    "dropped": s.dropped,
                }
                for s in self.streams
            ],
        }


def inspect_path(path: str | Path) -> InspectReport:
    """Validate ``path`` and summarise it: a session folder, a dataset or corpus zarr, an MCAP file,
    or a rig profile."""
    path = Path(path)
    if is_session_dir(path):
        return inspect_session(path)
    if path.is_dir() and ((path / ".zgroup").exists() or (path / "zarr.json").exists()):
        return _inspect_zarr(path)
    if path.is_file() and path.suffix == ".mcap":
        return _inspect_mcap(path)
    if path.is_file() and path.suffix in (".yaml", ".yml"):
        rig = read_rig(path)
        facts = {"name": rig.name, "joints": len(rig.joint_names), "cameras": [c.name for c in rig.cameras]}
        return InspectReport("rig", path, facts)
    raise FormatError(
        path, None, "not a session folder, zarr dataset or corpus, MCAP file or rig profile", "one of those"
    )


def inspect_session(root: str | Path) -> InspectReport:
    """Read every stream of a session with its own reader and summarise it on the session clock."""
    session = read_session(root)
    rig = read_rig(session.rig_path)
    reports = [_stream_report(session, name, rig) for name in sorted(session.streams)]
    facts = {
        "task": session.task,
        "operator": session.operator,
        "success": session.success,
        "start_time": session.start_time,
        "rig": rig.name,
        "duration_s": max(r.end_s for r in reports) - min(r.start_s for r in reports),
    }
    logger.info("inspected session %s: %d streams", session.root, len(reports))
    return InspectReport("session", session.root, facts, reports)


def _stream_report(session: Session, name: str, rig: Any) -> StreamReport:
    entry = session.streams[name]
    ranges: dict[str, tuple[float, float]] = {}
    warnings: tuple[str, ...] = ()
    if name == "robot":
        log = read_robot_stream(entry, rig)
        t = log.t_s
        ranges["joint_positions_rad"] = _range(log.joint_positions)
        ranges["target_ee_position_m"] = _range(log.target_ee[:, :3])
        ranges["hand_targets_rad"] = _range(log.hand_targets)
    elif entry.kind == "manus_csv":
        glove = read_manus_csv(entry.path)
        t = glove.t_s
        ranges["angle_deg"] = _range(glove.values_deg)
    elif entry.kind == "motive_csv":
        take = read_motive_csv(entry.path)
        t, warnings = take.t_s, take.warnings
        body = take.rigid_bodies.get(rig.mocap.rigid_body)
        if body is None:
            raise FormatError(
                entry.path, None, f"no rigid body {rig.mocap.rigid_body!r}", "the rig's mocap rigid body"
            )
        ranges["position_m"] = _range(body.position_m)
        ranges["visible_fraction"] = (float(np.isfinite(body.position_m[:, 0]).mean()),) * 2
    elif name == "tactile":
        tactile = read_tactile_stream(entry, rig)
        t = tactile.t_s
        ranges["fx_fy_n"] = _range(tactile.forces[..., :2])
        ranges["fz_n"] = _range(tactile.forces[..., 2])
    else:
        with open_camera_bag(entry) as bag:
            t = bag.depth_stamps_s
            ranges["color_frames"] = (float(len(bag.color_stamps_s)),) * 2
            middle = len(t) // 2
            for _, depth in bag.iter_depth([middle]):
                valid = depth[depth > 0] * bag.depth_scale_m
                ranges["depth_m_middle_frame"] = _range(valid) if valid.size else (0.0, 0.0)
                ranges["depth_valid_fraction_middle_frame"] = (float((depth > 0).mean()),) * 2
    t = np.asarray(t, dtype=np.float64) + entry.clock_offset_s
    return StreamReport(
        name=name,
        kind=entry.kind,
        frames=len(t),
        start_s=float(t[0]),
        end_s=float(t[-1]),
        rate_hz=float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else 0.0,
        nominal_rate_hz=entry.rate_hz,
        gaps=_gaps(t, entry.rate_hz),
        ranges=ranges,
        warnings=warnings,
        jitter_s=float(np.std(np.diff(t))) if len(t) > 2 else 0.0,
    )


def _range(values: npt.NDArray[Any]) -> tuple[float, float]:
    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    return (float(finite.min()), float(finite.max())) if finite.size else (float("nan"), float("nan"))


def _gaps(t: npt.NDArray[np.float64], nominal_rate_hz: float) -> list[tuple[float, float]]:
    steps = np.diff(t)
    where = np.flatnonzero(steps > GAP_PERIODS / nominal_rate_hz)
    return [(float(t[i]), float(t[i + 1])) for i in where]


def _inspect_mcap(path: Path) -> InspectReport:
    from formats.mcap_session import summarize_mcap

    summary = summarize_mcap(path)
    facts = {
        "channels": {
            topic: {"schema": schema, "messages": count}
            for topic, (schema, count) in sorted(summary.channels.items())
        },
        "start_ns": summary.start_ns,
        "end_ns": summary.end_ns,
        "metadata": list(summary.metadata),
    }
    return InspectReport("mcap", path, facts)


def _inspect_zarr(path: Path) -> InspectReport:
    """A training dataset (``transdex_dataset`` metadata) or a pre-training corpus."""
    from formats.dataset_zarr import DatasetReader
    from formats.zarr_read import open_group

    attributes = open_group(path, "a TransDex dataset or corpus (zarr)").attrs
    if "transdex_corpus" in attributes:
        from formats.corpus_zarr import validate_corpus

        info = validate_corpus(path)
        facts = {
            "samples": info.layout.num_samples,
            "grasps": info.layout.num_grasps,
            "variants_per_grasp": info.layout.variants_per_grasp,
            "input_points": info.layout.num_input_points,
            "object_points": info.layout.num_object_points,
            "categories": list(info.categories),
            "held_out_category": info.held_out_category,
            "seed": info.seed,
            "splits": info.splits,
            "chunks_done": info.chunks_done,
        }
        return InspectReport("corpus", path, facts)
    reader = DatasetReader.open(path)
    lengths = np.diff(reader.episode_ends, prepend=0)
    facts = {
        "episodes": reader.num_episodes,
        "frames": reader.num_frames,
        "frames_per_episode": [int(lengths.min()), int(lengths.max())] if reader.num_episodes else [0, 0],
        "tasks": {
            task: sum(e.task == task for e in reader.episodes)
            for task in sorted({e.task for e in reader.episodes})
        },
        "successes": sum(e.success for e in reader.episodes),
        "sessions": sorted(reader.source_sessions()),
        "keys": {
            key: {"shape": list(f.shape), "dtype": f.dtype} for key, f in sorted(reader.shape_meta.items())
        },
        "zarr_format": reader.zarr_format,
    }
    return InspectReport("dataset", path, facts)
