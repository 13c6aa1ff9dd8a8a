"""`transdex check PATH`: every check of a session, or the checks a dataset's stored arrays allow."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from formats.errors import FormatError
from formats.session import is_session_dir, read_session
from transdex.check.config import CheckConfig
from transdex.check.contact import check_contact
from transdex.check.dataset import check_dataset_episodes
from transdex.check.extrinsics import check_extrinsics
from transdex.check.frames import SessionFrames, load_frames
from transdex.check.observation import check_observation
from transdex.check.report import CheckReport, EpisodeReport
from transdex.check.streams import check_streams
from transdex.check.timing import check_timing
from transdex.inspection import inspect_session

logger = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]  # (stage, done, total)


def check_path(
    path: str | Path, config: CheckConfig | None = None, progress: Progress | None = None
) -> tuple[CheckReport, SessionFrames | None]:
    """Check a session folder (every check) or a dataset zarr (those its arrays allow); also the frames
    a session's checks read (for the Rerun view), None for a dataset."""
    path, config = Path(path), config or CheckConfig()
    started = time.perf_counter()
    if is_session_dir(path):
        episode, frames = check_session(path, config, progress)
        recording = float(frames.aligned.t_s[-1] - frames.aligned.t_s[0])
        return CheckReport(path, [episode], time.perf_counter() - started, recording), frames
    if path.is_dir() and ((path / ".zgroup").exists() or (path / "zarr.json").exists()):
        episodes, recording = check_dataset_episodes(path, config)
        return CheckReport(path, episodes, time.perf_counter() - started, recording), None
    raise FormatError(path, None, "not a session folder or a dataset zarr", "one of those")


def check_session(
    root: str | Path, config: CheckConfig | None = None, progress: Progress | None = None
) -> tuple[EpisodeReport, SessionFrames]:
    """Every check of one session; also the frames they read (for the Rerun view)."""
    session, config = read_session(root), config or CheckConfig()
    stages = 6
    step = (lambda stage, done: progress(stage, done, stages)) if progress is not None else (lambda *_: None)
    step("read", 0)
    streams = check_streams(inspect_session(root).streams, config)
    frames = load_frames(session, config)
    step("extrinsics", 1)
    extrinsics, worst = check_extrinsics(frames)
    step("timing", 2)
    timing = check_timing(frames)
    step("tactile", 3)
    contact, worst_contact = check_contact(frames)
    step("observation", 4)
    observation, worst_observation = check_observation(frames)
    step("done", stages)
    findings = extrinsics + timing + contact + observation + streams
    worst_frames = worst | worst_contact | worst_observation
    logger.info(
        "checked %s: %d of %d findings flagged",
        session.root.name,
        sum(f.flagged for f in findings),
        len(findings),
    )
    return EpisodeReport(session.root.name, "session", findings, worst_frames), frames


def worst_samples(frames: SessionFrames, episode: EpisodeReport) -> list[int]:
    """Indices into the sampled frames of every worst frame the report names, sorted."""
    times = {t for values in episode.worst_frames.values() for t in values}
    return sorted({int(np.argmin(np.abs(frames.t_s - t))) for t in times})
