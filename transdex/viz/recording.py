"""The life of one Rerun view file: a deterministic recording id, a write-then-rename ``.rrd``, the
helpers every view logs with (series, time columns, force colours), and opening a viewer on the result.

Each ``write_*_view`` opens its recording with ``open_recording`` and logs through the module-level
``rr.*`` functions inside it. ``log_time`` and ``log_tick`` are switched off, so the only timelines are the
ones a view sets (``frame``, ``session_time``, ``sample``), and the recording id is a UUID5 of the view's
inputs: the same inputs give the same recording, which a viewer then replaces instead of duplicating.
"""

from __future__ import annotations

import contextlib
import logging
import subprocess
import sys
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from formats.atomic import atomic_path

logger = logging.getLogger(__name__)

APPLICATION_ID = "transdex"
FRAME_TIMELINE = "frame"  # dataset frame index within the episode
SESSION_TIMELINE = "session_time"  # seconds on the session clock (device time + manifest clock offset)
_NAMESPACE = uuid.UUID("0b6f3c1e-2a47-5d1b-9c1e-7f4d2b8a9e10")  # TransDex's own UUID5 namespace


def recording_id(view: str, *parts: object) -> str:
    """A UUID5 of the view name and its inputs (paths, checksums, indices): same inputs, same id."""
    return str(uuid.uuid5(_NAMESPACE, "\x1f".join([view, *map(str, parts)])))


@contextlib.contextmanager
def open_recording(
    out_rrd: str | Path, recording: str, blueprint: rrb.Blueprint
) -> Iterator[rr.RecordingStream]:
    """Open a recording saved to ``out_rrd`` (temporary file, renamed into place once complete).

    Inside the block the recording is the thread's active one, so ``rr.log`` and ``rr.send_columns``
    write to it; leaving the block writes the file's footer.
    """
    with atomic_path(out_rrd) as tmp:
        stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording)
        stream.set_log_time_enabled(False)
        stream.set_log_tick_enabled(False)
        with stream:
            stream.save(tmp, default_blueprint=blueprint)
            yield stream
        stream.disconnect()
    logger.info("wrote %s", out_rrd)


def time_columns(
    frame: npt.ArrayLike | None = None, session_time_s: npt.ArrayLike | None = None
) -> list[rr.TimeColumn]:
    """The index columns of a batch of rows: frame numbers (F,) and/or session times (F,) in s."""
    columns = []
    if frame is not None:
        columns.append(rr.TimeColumn(FRAME_TIMELINE, sequence=np.asarray(frame, dtype=np.int64)))
    if session_time_s is not None:
        columns.append(rr.TimeColumn(SESSION_TIMELINE, duration=np.asarray(session_time_s, dtype=np.float64)))
    return columns


def set_time(frame: int | None = None, session_time_s: float | None = None) -> None:
    """Set the active recording's frame and/or session time before logging one frame."""
    if frame is not None:
        rr.set_time(FRAME_TIMELINE, sequence=int(frame))
    if session_time_s is not None:
        rr.set_time(SESSION_TIMELINE, duration=float(session_time_s))


def log_series(
    entity: str, names: Sequence[str], values: npt.ArrayLike, indexes: list[rr.TimeColumn]
) -> None:
    """One line per column of ``values`` (F, C) at ``entity``: names once (static), then the rows in bulk.

    Non-finite values are left out as gaps (a NaN scalar draws nothing).
    """
    values = np.asarray(values, dtype=np.float64)
    values = values[:, None] if values.ndim == 1 else values
    if values.shape[1] != len(names):
        raise ValueError(f"{entity}: {values.shape[1]} columns, expected {len(names)} names")
    rr.log(entity, rr.SeriesLines(names=list(names)), static=True)
    rr.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))


def scalar_colors(
    values: npt.ArrayLike, low: float, high: float, colormap: str = "viridis"
) -> npt.NDArray[np.uint8]:
    """RGB (N, 3) uint8 of ``values`` (N,) through a matplotlib colormap over [low, high] (clipped)."""
    from matplotlib import colormaps

    values = np.asarray(values, dtype=np.float64)
    span = max(high - low, 1e-12)
    rgba = colormaps[colormap](np.clip((values - low) / span, 0.0, 1.0))
    return (np.asarray(rgba)[..., :3] * 255).round().astype(np.uint8)


def force_image_colors(image: npt.ArrayLike, high_n: float) -> npt.NDArray[np.uint8]:
    """Force images (..., H, W, 3) N as RGB (..., H, W, 3) uint8: each pixel's |F| through ``inferno`` over
    [0, high_n] (black: no force), so a contact reads at a glance; the signed axes stay in the dataset."""
    image = np.asarray(image, dtype=np.float64)
    magnitude = np.linalg.norm(image, axis=-1)
    return scalar_colors(magnitude.ravel(), 0.0, high_n, "inferno").reshape(*magnitude.shape, 3)


def log_image_columns(entity: str, images: npt.NDArray[np.uint8], indexes: list[rr.TimeColumn]) -> None:
    """RGB images (F, H, W, 3) uint8 at ``entity``, one per row of ``indexes``, sent in bulk."""
    count, height, width = images.shape[:3]
    image_format = rr.components.ImageFormat(
        width=width, height=height, channel_datatype="U8", color_model="RGB"
    )
    rr.send_columns(
        entity,
        indexes=indexes,
        columns=rr.Image.columns(
            buffer=np.ascontiguousarray(images).reshape(count, -1), format=[image_format] * count
        ),
    )


def open_viewer(rrd: str | Path, serve: bool = False, web_port: int = 9090) -> subprocess.Popen[bytes]:
    """Start the Rerun viewer on ``rrd``: the native viewer (``rerun FILE``), or with ``serve`` the web
    viewer hosted on ``web_port`` (``rerun --serve-web FILE``). Returns the viewer process, started in
    its own process group: ``python -m rerun`` runs the viewer binary as a child, so stop both with
    ``os.killpg(process.pid, signal.SIGTERM)``. The caller decides whether to wait for it.
    """
    command = [sys.executable, "-m", "rerun", str(rrd)]
    if serve:
        command += ["--serve-web", "--web-viewer-port", str(web_port)]
    logger.info("starting the viewer: %s", " ".join(command[2:]))
    return subprocess.Popen(command, start_new_session=True)
