"""`transdex convert`: raw sessions -> one training dataset (zarr) and one MCAP per session.

Per session: read and align every stream (``streams``), compute the paper's observations frame by
frame (``observations``), write the MCAP, then add the session's episodes to the dataset. Frames are
processed in blocks of ``icp_every`` frames, each block starting from the calibration, so the output
does not depend on how many worker processes share the blocks. Each session is committed to the
dataset on its own (copy-on-write append), so an interrupted run keeps what it finished and a
re-run with ``append`` converts only the sessions that are missing.

Folders in the authors' processed layout (``epNNN/meta.npz``, docs/formats/authors-layout.md) are
committed as one episode each, with the default rig and no MCAP (their files hold no camera images).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import json
import logging
import multiprocessing
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from formats.authors_layout import authors_episode_checksum, is_authors_episode, read_authors_episode
from formats.camera_bag import open_camera_bag
from formats.dataset_zarr import DatasetReader, DatasetWriter, EpisodeInfo
from formats.errors import ConfigError, FormatError, TransDexError
from formats.mcap_session import SessionMcapWriter
from formats.realsense_bag import RealSenseBag
from formats.rig import Rig, load_default_rig, read_rig
from formats.session import Session, StreamEntry, is_session_dir, read_session, session_checksum
from transdex import keys
from transdex.pipeline.authors_import import episode_arrays
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.mcap_export import McapExport, start_time_ns
from transdex.pipeline.observations import (
    CameraFrame,
    CloudFrame,
    block_clouds,
    force_images,
    shape_meta,
    state_and_actions,
)
from transdex.pipeline.streams import AlignedSession, align_session
from transdex.robot.assembly import RobotModel

logger = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]  # (session name, frames done, frames total)
SESSION, AUTHORS_LAYOUT = "session", "authors-layout"
SOURCES = ("auto", SESSION, AUTHORS_LAYOUT)  # "auto": session.json -> session, meta.npz -> authors' episode
MCAP_FRAMES_PENDING = 20  # frames handed to the MCAP thread and not yet written (two cameras' images each)


@dataclass(frozen=True)
class SessionResult:
    """What happened to one session."""

    session: str
    status: str  # "converted", "skipped" (already in the dataset) or "failed"
    error: str | None = None
    episodes: int = 0
    frames: int = 0
    recording_s: float = 0.0
    wall_s: float = 0.0
    gaps: list[dict[str, Any]] = field(default_factory=list)
    dropped_frames: int = 0  # frames in gaps or in valid runs too short to keep
    empty_cloud_frames: int = 0  # frames with no depth point in the workspace (clouds are zeros)
    mcap: str | None = None
    source: str = SESSION  # or AUTHORS_LAYOUT: one episode, never an MCAP (the layout has no camera images)


@dataclass(frozen=True)
class ConvertSummary:
    """The result of one conversion run."""

    dataset: str
    sessions: list[SessionResult]
    wall_s: float

    @property
    def failed(self) -> list[SessionResult]:
        return [s for s in self.sessions if s.status == "failed"]

    def to_dict(self) -> dict[str, Any]:
        converted = [s for s in self.sessions if s.status == "converted"]
        recording = sum(s.recording_s for s in converted)
        return {
            "dataset": self.dataset,
            "wall_s": self.wall_s,
            "converted": len(converted),
            "skipped": sum(s.status == "skipped" for s in self.sessions),
            "failed": len(self.failed),
            "episodes": sum(s.episodes for s in converted),
            "frames": sum(s.frames for s in converted),
            "recording_s": recording,
            "realtime_factor": recording / self.wall_s if self.wall_s > 0 else None,
            "sessions": [dataclasses.asdict(s) for s in self.sessions],
        }


def convert_sessions(
    session_dirs: Sequence[Path],
    zarr_path: Path,
    mcap_dir: Path | None,
    config: ConvertConfig,
    *,
    workers: int = 1,
    append: bool = False,
    zarr_format: int = 2,
    progress: Progress | None = None,
    source: str = "auto",
    task: str = keys.UNKNOWN_TASK,
) -> ConvertSummary:
    """Convert ``session_dirs`` (sorted) into the dataset at ``zarr_path`` and MCAPs in ``mcap_dir``.

    A session that fails is reported and skipped; the others still convert. With ``append``, sessions
    whose content checksum is already in the dataset are skipped. ``source`` says how to read each
    folder (one of SOURCES); ``task`` labels the authors' episodes, whose files do not name it.
    """
    if source not in SOURCES:
        raise ConfigError("source", f"{source!r}, expected one of {', '.join(SOURCES)}")
    started = time.perf_counter()
    zarr_path = Path(zarr_path)
    if zarr_path.exists() and not append:
        raise FormatError(zarr_path, None, "already exists", "a new path, or --append to add sessions to it")
    existing = DatasetReader.open(zarr_path).source_sessions() if zarr_path.exists() else {}
    known_checksums = set(existing.values())
    results: list[SessionResult] = []
    pool = _Workers(workers) if workers > 1 else None
    try:
        for directory in sorted(Path(d) for d in session_dirs):
            session_started = time.perf_counter()
            try:
                authors = source == AUTHORS_LAYOUT or (
                    source == "auto" and is_authors_episode(directory) and not is_session_dir(directory)
                )
                session = None if authors else read_session(directory)
                checksum = authors_episode_checksum(directory) if authors else session_checksum(session)
                if checksum in known_checksums:
                    name = _authors_name(directory) if authors else directory.name
                    results.append(
                        SessionResult(name, "skipped", source=AUTHORS_LAYOUT if authors else SESSION)
                    )
                    continue
                if session is None:
                    result = _convert_authors(
                        directory, checksum, zarr_path, config, zarr_format, task, progress
                    )
                else:
                    result = _convert_one(
                        session, checksum, zarr_path, mcap_dir, config, zarr_format, pool, progress
                    )
                known_checksums.add(checksum)
                results.append(result)
            except TransDexError as error:
                logger.info("%s failed: %s", directory.name, error)  # the caller reports it (CLI line, JSON)
                results.append(
                    SessionResult(
                        directory.name,
                        "failed",
                        error=str(error),
                        wall_s=time.perf_counter() - session_started,
                    )
                )
    finally:
        if pool is not None:
            pool.shutdown()
    return ConvertSummary(str(zarr_path), results, time.perf_counter() - started)


class _Workers:
    """Worker processes for the blocks' clouds, started when the conversion starts.

    They come from a fork server that imports the observation code once (open3d and scipy among it) and
    forks each worker from it ready to run, 1-2 s after the start; workers of a plain fork server would
    each import it on their first block, competing with the parent for the cores. Starting them blocks
    until the fork server has imported, so a thread does it, and until every worker is up ``submit``
    computes a block in the parent instead of queueing it behind their start-up (blocks are independent,
    so the output is the same).
    """

    def __init__(self, count: int):
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload([block_clouds.__module__])  # what a worker runs, not all of convert
        self.count = count
        self.pool = cf.ProcessPoolExecutor(max_workers=count, mp_context=context)
        self.ready = threading.Event()
        threading.Thread(target=self._start, daemon=True).start()

    def _start(self) -> None:
        try:  # one process is started per submission, up to max_workers
            started = [self.pool.submit(int) for _ in range(self.count)]
        except RuntimeError:  # the conversion ended (and shut the pool down) before the workers started
            return
        cf.wait(started)
        if not any(f.cancelled() or f.exception() is not None for f in started):
            self.ready.set()

    def submit(self, fn: Callable[..., Any], *args: Any) -> cf.Future:
        if self.ready.is_set():
            return self.pool.submit(fn, *args)
        computed: cf.Future = cf.Future()
        computed.set_result(fn(*args))
        return computed

    def shutdown(self) -> None:
        self.pool.shutdown(cancel_futures=True)


def _convert_one(
    session: Session,
    checksum: str,
    zarr_path: Path,
    mcap_dir: Path | None,
    config: ConvertConfig,
    zarr_format: int,
    pool: _Workers | None,
    progress: Progress | None,
) -> SessionResult:
    started = time.perf_counter()
    rig = read_rig(session.rig_path)
    robot = RobotModel.from_rig(rig)
    with contextlib.ExitStack() as stack:
        entries = {
            c.name: session.streams[f"camera/{c.name}"]
            for c in rig.cameras
            if f"camera/{c.name}" in session.streams
        }
        bags = _open_bags(stack, entries)
        return _convert_open(
            session,
            checksum,
            rig,
            robot,
            bags,
            zarr_path,
            mcap_dir,
            config,
            zarr_format,
            pool,
            progress,
            started,
        )


def _open_bags(stack: contextlib.ExitStack, entries: dict[str, StreamEntry]) -> dict[str, RealSenseBag]:
    """Each camera's bag opened on a thread of its own: opening checks every image header, which
    decompresses the whole bag (lz4 releases the GIL), so two cameras take about the time of one. The bags
    that opened are closed with ``stack``; a failure is raised for the first failing camera in rig order."""
    with cf.ThreadPoolExecutor(max(1, len(entries))) as threads:
        opening = {name: threads.submit(open_camera_bag, entry) for name, entry in entries.items()}
    for future in opening.values():
        if future.exception() is None:
            stack.enter_context(future.result())
    return {name: future.result() for name, future in opening.items()}


def _convert_open(
    session: Session,
    checksum: str,
    rig: Rig,
    robot: RobotModel,
    bags: dict[str, RealSenseBag],
    zarr_path: Path,
    mcap_dir: Path | None,
    config: ConvertConfig,
    zarr_format: int,
    pool: _Workers | None,
    progress: Progress | None,
    started: float,
) -> SessionResult:
    aligned = align_session(session, rig, config, bags)
    segments, short = aligned.segments(config.min_segment_frames)
    if not segments:
        raise FormatError(
            session.manifest_path,
            "streams",
            "no run of valid frames long enough to keep",
            f"at least {config.min_segment_frames} frames with every required stream",
        )
    frames = np.concatenate([np.arange(a, b) for a, b in segments])
    rows = _frame_rows(rig, robot, aligned)
    link_poses = robot.link_poses(aligned.joint_positions[frames])
    taxel_positions, _ = robot.taxel_model.taxels(link_poses)

    clouds: list[CloudFrame] = []
    mcap_path = None if mcap_dir is None else Path(mcap_dir) / f"{session.root.name}.mcap"
    metadata = {
        "rig": {"yaml": session.rig_path.read_text(encoding="utf-8")},
        "manifest": {"json": json.dumps(session.document, sort_keys=True)},
        "conversion": {"config": json.dumps(config.to_dict(), sort_keys=True), "checksum": checksum},
    }
    # The MCAP is written on a thread of its own, in frame order, at most MCAP_FRAMES_PENDING frames behind:
    # its chunk compression, checksums and file writes release the GIL and overlap the bag reading here.
    with _maybe_mcap(mcap_path, metadata) as mcap, cf.ThreadPoolExecutor(1) as mcap_thread:
        export = (
            None
            if mcap is None
            else McapExport(mcap, rig, robot.link_names, start_time_ns(session.start_time))
        )
        writes: deque[cf.Future] = deque()
        blocks = _blocks(len(frames), config.icp_every)
        image_blocks = _image_blocks(bags, aligned, frames, blocks)
        done = 0
        for (start, stop), images, clouds_of_block in _cloud_blocks(
            rig, robot, config, image_blocks, blocks, link_poses, taxel_positions, aligned, frames, pool
        ):
            for offset, cloud in enumerate(clouds_of_block):
                i = start + offset
                clouds.append(cloud)
                if export is not None:
                    frame = int(frames[i])
                    writes.append(
                        mcap_thread.submit(
                            export.write_frame,
                            float(aligned.t_s[frame]),
                            link_poses[i],
                            images[offset],
                            cloud,
                            rows[keys.FORCE_IMAGE][frame],
                            {k: v[frame] for k, v in rows.items()},
                        )
                    )
                    if len(writes) > MCAP_FRAMES_PENDING:
                        writes.popleft().result()  # bounds memory; raises a failed write
            done = stop
            if progress is not None:
                progress(session.root.name, done, len(frames))
        while writes:
            writes.popleft().result()

    episodes = _episodes(rows, clouds, taxel_positions, frames, segments)
    _commit(
        zarr_path,
        rig,
        config,
        zarr_format,
        episodes,
        checksum,
        source_session=session.root.name,
        task=session.task,
        success=session.success,
        extra=_session_extra(session),
    )
    recording = (
        float(sum((aligned.t_s[b - 1] - aligned.t_s[a]) for a, b in segments)) + len(segments) / config.fps
    )
    return SessionResult(
        session=session.root.name,
        status="converted",
        episodes=len(episodes),
        frames=len(frames),
        recording_s=recording,
        wall_s=time.perf_counter() - started,
        gaps=[{"stream": g.stream, "start_s": g.start_s, "end_s": g.end_s} for g in aligned.gaps],
        dropped_frames=int(aligned.t_s.size - len(frames)),
        empty_cloud_frames=sum(c.empty for c in clouds),
        mcap=None if mcap_path is None else str(mcap_path),
    )


def _convert_authors(
    directory: Path,
    checksum: str,
    zarr_path: Path,
    config: ConvertConfig,
    zarr_format: int,
    task: str,
    progress: Progress | None,
) -> SessionResult:
    """Commit one episode of the authors' layout, with the default rig (their folders hold none)."""
    started = time.perf_counter()
    name = _authors_name(directory)
    episode = read_authors_episode(directory)
    rig = load_default_rig()
    arrays = episode_arrays(episode, rig, config)
    t = episode.timestamp_s
    _commit(
        zarr_path,
        rig,
        config,
        zarr_format,
        [arrays],
        checksum,
        source_session=name,
        task=task,
        success=episode.success,
        extra={"source": AUTHORS_LAYOUT, "source_start_s": float(t[0])},
    )
    if progress is not None:
        progress(name, episode.num_frames, episode.num_frames)
    period = float(np.median(np.diff(t))) if t.size > 1 else 1.0 / config.fps
    return SessionResult(
        name,
        "converted",
        episodes=1,
        frames=episode.num_frames,
        recording_s=float(t[-1] - t[0]) + period,
        wall_s=time.perf_counter() - started,
        source=AUTHORS_LAYOUT,
    )


def _authors_name(directory: Path) -> str:
    """``<parent>/<epNNN>``: the authors number episodes per task folder, so ``ep000`` alone repeats."""
    resolved = directory.resolve()
    return f"{resolved.parent.name}/{resolved.name}" if resolved.parent.name else resolved.name


def _frame_rows(rig: Rig, robot: RobotModel, aligned: AlignedSession) -> dict[str, npt.NDArray]:
    """Dataset values that need no images, for every frame of the clock."""
    rows = state_and_actions(rig, robot, aligned.joint_positions, aligned.target_ee, aligned.hand_targets)
    rows[keys.TACTILE_FORCES] = aligned.tactile_forces
    rows[keys.FORCE_IMAGE] = force_images(rig, aligned.tactile_forces)
    rows[keys.GLOVE] = aligned.glove_deg.astype(np.float32)
    rows[keys.GLOVE_VALID] = aligned.glove_valid
    rows[keys.MOCAP] = aligned.mocap.astype(np.float32)
    rows[keys.MOCAP_VALID] = aligned.mocap_valid
    rows[keys.TIMESTAMP] = aligned.t_s
    return rows


def _blocks(count: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(a + size, count)) for a in range(0, count, size)]


def _image_blocks(
    bags: dict[str, RealSenseBag],
    aligned: AlignedSession,
    frames: npt.NDArray[np.int64],
    blocks: list[tuple[int, int]],
) -> Iterator[list[list[CameraFrame]]]:
    """For each block, per frame the images of every camera, read in one pass over each bag."""
    cameras = [
        CameraImages(bags[t.name], t.depth_indices[frames], t.color_indices[frames], t.name)
        for t in aligned.cameras
    ]
    position = 0
    for start, stop in blocks:
        block = []
        for _ in range(start, stop):
            block.append([camera.frame(position) for camera in cameras])
            position += 1
        yield block


class CameraImages:
    """One camera's depth and color for frame after frame, from a single pass over its bag.

    The wanted indices are nondecreasing (the clock moves forward), so only the images still ahead
    are kept; a camera slower than the dataset clock repeats its last image.
    """

    def __init__(
        self,
        bag: RealSenseBag,
        depth_indices: npt.NDArray[np.int64],
        color_indices: npt.NDArray[np.int64],
        name: str,
    ):
        self.name = name
        self.wanted = {"depth": depth_indices, "color": color_indices}
        self.images = bag.iter_images(np.unique(depth_indices), np.unique(color_indices))
        self.kept: dict[tuple[str, int], np.ndarray] = {}

    def frame(self, position: int) -> CameraFrame:
        needed = {kind: int(indices[position]) for kind, indices in self.wanted.items()}
        while any((kind, index) not in self.kept for kind, index in needed.items()):
            kind, index, _, image = next(self.images)
            self.kept[(kind, index)] = image
        for key in [k for k in self.kept if k[1] < needed[k[0]]]:
            del self.kept[key]
        return CameraFrame(
            self.name, self.kept[("depth", needed["depth"])], self.kept[("color", needed["color"])]
        )


def _cloud_blocks(
    rig: Rig,
    robot: RobotModel,
    config: ConvertConfig,
    image_blocks: Iterator[list[list[CameraFrame]]],
    blocks: list[tuple[int, int]],
    link_poses: np.ndarray,
    taxel_positions: np.ndarray,
    aligned: AlignedSession,
    frames: npt.NDArray[np.int64],
    pool: _Workers | None,
) -> Iterator[tuple[tuple[int, int], list[list[CameraFrame]], list[CloudFrame]]]:
    """Clouds of each block, in order; with a pool, a bounded number of blocks is in flight."""

    def job(block: tuple[int, int], images: list[list[CameraFrame]]) -> tuple[Any, ...]:
        a, b = block
        return (
            rig,
            robot,
            config,
            images,
            link_poses[a:b],
            taxel_positions[a:b],
            aligned.tactile_forces[frames[a:b]],
        )

    if pool is None:
        for block, images in zip(blocks, image_blocks):
            yield block, images, block_clouds(*job(block, images))
        return
    in_flight: deque[tuple[tuple[int, int], list[list[CameraFrame]], cf.Future]] = deque()
    limit = 2 * pool.count
    for block, images in zip(blocks, image_blocks):
        # Workers get only the pixels the back-projection reads: a ninth of the bytes to pickle and pipe.
        strided = [[image.strided(config.depth_stride) for image in frame] for frame in images]
        in_flight.append((block, images, pool.submit(block_clouds, *job(block, strided))))
        if len(in_flight) >= limit:
            done_block, done_images, future = in_flight.popleft()
            yield done_block, done_images, future.result()
    while in_flight:
        done_block, done_images, future = in_flight.popleft()
        yield done_block, done_images, future.result()


def _episodes(
    rows: dict[str, npt.NDArray],
    clouds: list[CloudFrame],
    taxel_positions: np.ndarray,
    frames: npt.NDArray[np.int64],
    segments: list[tuple[int, int]],
) -> list[dict[str, npt.NDArray]]:
    """One dict of (T, ...) arrays per valid segment."""
    episodes = []
    offset = 0
    for a, b in segments:
        count = b - a
        chosen = slice(offset, offset + count)
        block = clouds[chosen]
        episode = {key: np.ascontiguousarray(value[a:b]) for key, value in rows.items()}
        episode[keys.GLOBAL_CLOUD_ZARR] = np.stack([c.global_cloud for c in block])
        episode[keys.HAND_OBJECT_CLOUD] = np.stack([c.hand_object_cloud for c in block])
        episode[keys.HAND_OBJECT_CLOUD_VISION] = np.stack([c.hand_object_cloud_vision for c in block])
        episode[keys.TACTILE_POINTS] = np.stack([c.tactile_points for c in block])
        episode[keys.TACTILE_POINTS_MASK] = np.stack([c.tactile_points_mask for c in block])
        episode[keys.TACTILE_POINT_FORCES] = np.stack([c.tactile_point_forces for c in block])
        episode[keys.TAXEL_POSITIONS] = taxel_positions[chosen].astype(np.float32)
        episodes.append(episode)
        offset += count
    return episodes


def _session_extra(session: Session) -> dict[str, Any]:
    """Each episode's ``extra``: the operator, and the manifest's ``source`` when it has one (a simulator's
    seed and objects: the privileged object pose, transdex/sim/privileged.py)."""
    source = session.document.get("source")
    return {"operator": session.operator} | ({"session_source": source} if isinstance(source, dict) else {})


def _commit(
    zarr_path: Path,
    rig: Rig,
    config: ConvertConfig,
    zarr_format: int,
    episodes: list[dict[str, npt.NDArray]],
    checksum: str,
    *,
    source_session: str,
    task: str,
    success: bool,
    extra: dict[str, Any],
) -> None:
    """Add one source's episodes to the dataset in one copy-on-write commit; ``extra`` goes into each."""
    if zarr_path.exists():
        if DatasetReader.open(zarr_path).rig_document != json.loads(json.dumps(rig.document)):
            raise FormatError(
                rig.source_path, None, "rig differs from the dataset's rig", "one rig per dataset"
            )
        writer = DatasetWriter.append_to(zarr_path)
    else:
        writer = DatasetWriter.create(
            zarr_path, shape_meta(rig, config), rig.document, zarr_format=zarr_format
        )
    with writer:
        for index, arrays in enumerate(episodes):
            info = EpisodeInfo(
                source_session=source_session,
                task=task,
                success=success,
                source_checksum=checksum,
                extra={
                    **extra,
                    "conversion": config.to_dict(),
                    "segment": index,
                    "segments": len(episodes),
                    "start_s": float(arrays[keys.TIMESTAMP][0]),
                    "end_s": float(arrays[keys.TIMESTAMP][-1]),
                },
            )
            writer.add_episode(arrays, info)


class _NoMcap:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def _maybe_mcap(path: Path | None, metadata: dict[str, dict[str, str]]) -> Any:
    # lz4: a third of zstd's time on raw camera images, which dominate the file.
    return _NoMcap() if path is None else SessionMcapWriter.create(path, metadata=metadata, compression="lz4")
