"""Generate the pre-training corpus: sharded, resumable and deterministic (paper, "Pre-training Dataset").

Example::

    from pathlib import Path
    from transdex.corpus.generate import CorpusConfig, generate_corpus
    summary = generate_corpus(Path("corpus.zarr"), CorpusConfig(), num_grasps=25_000, seed=0, workers=2)

What grasp g holds depends only on (seed, g): its glass comes from ``SeedSequence(seed)`` child
(g, 0), its attempts from (g, 1, a), its ground-truth sampling from (g, 2) and variant v from
(g, 3, v), each built directly with ``spawn_key`` (identical to ``SeedSequence(seed).spawn``'s
children, without materialising millions of them). Work is split in chunks of ``chunk_grasps``
grasps; chunk c belongs to shard c % num_shards, and a worker process simulates a whole chunk from
a freshly reset pybullet world, so neither the number of workers nor of shards changes a byte.
A chunk is written whole and then marked done; ``resume`` skips the done chunks.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh

from formats.corpus_zarr import SPLITS, CorpusLayout, create_corpus, done_chunks, write_chunk
from formats.errors import ConfigError
from formats.rig import load_default_rig
from transdex.config import config_from_dict, config_to_dict
from transdex.corpus.depth_view import DepthViewConfig, DepthViewer
from transdex.corpus.grasps import (
    REJECTIONS,
    AttemptStats,
    ClearanceSpheres,
    GraspConfig,
    GraspSimulator,
    HandModel,
    synthesize_grasp,
)
from transdex.corpus.noise import NoiseConfig, apply_noise, draw_noise
from transdex.corpus.sampling import LinkSurfacePool, SurfaceMesh
from transdex.geometry.transforms import transform_points
from transdex.sim.glassware import CATEGORIES, glass_mesh, sample_glass

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
SPLIT_CODES = {name: code for code, name in enumerate(SPLITS)}


@dataclass(frozen=True)
class CorpusConfig:
    """What a corpus holds and how it is generated (written into its attributes)."""

    num_input_points: int = 2048  # n: hand + object points per sample
    num_object_points: int = 2048  # m: ground-truth object points per sample
    object_fraction: float = 0.5  # share of the n input points on the object (the rest on the hand)
    variants_per_grasp: int = 4  # V noisy samples per grasp
    chunk_grasps: int = 16  # grasps per zarr chunk and per work unit: 64 samples with V = 4
    categories: tuple[str, ...] = CATEGORIES
    held_out_category: str = "vase"  # test_unseen_category: the paper names vases; the most unlike shape
    shapes_per_category: int = 50  # shape indices 0..49 per category
    shape_modulo: int = 10  # shape % 10 == 9: test_unseen_shapes; == 8: val
    object_redraws: int = 4  # other glasses tried when one exhausts grasp.max_attempts
    hand_pool_points: int = 65536  # dense hand samples per worker, subsampled per variant
    grasp: GraspConfig = field(default_factory=GraspConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    depth_view: DepthViewConfig = field(default_factory=DepthViewConfig)  # object points from a rendered view

    def __post_init__(self) -> None:
        if self.num_input_points < 2 or self.num_object_points < 1:
            raise ConfigError("num_input_points", "n >= 2 and m >= 1 points expected")
        if not 0.0 < self.object_fraction < 1.0:
            raise ConfigError("object_fraction", f"{self.object_fraction}, expected in (0, 1)")
        if self.variants_per_grasp < 1 or self.chunk_grasps < 1:
            raise ConfigError("variants_per_grasp", "variants_per_grasp and chunk_grasps must be >= 1")
        unknown = [c for c in self.categories if c not in CATEGORIES]
        if unknown or not self.categories:
            raise ConfigError("categories", f"{unknown or 'none'}, expected some of {', '.join(CATEGORIES)}")
        if self.held_out_category not in self.categories:
            raise ConfigError(
                "held_out_category", f"{self.held_out_category!r}, expected one of the categories"
            )
        if self.shape_modulo < 3 or self.shapes_per_category % self.shape_modulo:
            raise ConfigError(
                "shapes_per_category",
                f"{self.shapes_per_category} shapes with modulo {self.shape_modulo}, "
                "expected modulo >= 3 and a multiple of it",
            )
        if self.object_redraws < 0:
            raise ConfigError("object_redraws", f"{self.object_redraws}, expected >= 0")
        if self.hand_pool_points < self.num_hand_points:
            raise ConfigError(
                "hand_pool_points", f"{self.hand_pool_points}, expected >= {self.num_hand_points}"
            )

    @property
    def num_object_input_points(self) -> int:
        """Object points in each input cloud."""
        return int(round(self.object_fraction * self.num_input_points))

    @property
    def num_hand_points(self) -> int:
        """Hand points in each input cloud."""
        return self.num_input_points - self.num_object_input_points

    def layout(self, num_grasps: int) -> CorpusLayout:
        """The on-disk layout of a corpus of ``num_grasps`` grasps."""
        return CorpusLayout(
            num_grasps,
            self.variants_per_grasp,
            self.chunk_grasps,
            self.num_input_points,
            self.num_object_points,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; ``from_dict`` inverts it."""
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CorpusConfig:
        """Rebuild from ``to_dict`` output; unknown keys and wrong types raise ``ConfigError``."""
        return config_from_dict(cls, data)


@dataclass(frozen=True)
class CorpusSummary:
    """What one ``generate_corpus`` call did (this shard only)."""

    accepted_grasps: int
    attempts: int
    acceptance_rate: float  # accepted / attempts
    samples_written: int
    chunks_written: int
    chunks_skipped: int  # already done (resume)
    rejected: dict[str, int]  # attempts by rejection reason
    physics_s: float
    sampling_s: float
    noise_s: float
    writing_s: float
    total_s: float  # wall clock

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the CLI's ``--json``)."""
        return asdict(self)


def child_rng(seed: int, *key: int) -> np.random.Generator:
    """Generator of ``SeedSequence(seed)``'s descendant at ``key``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def grasp_object(config: CorpusConfig, seed: int, grasp_index: int) -> tuple[int, int]:
    """(category index, shape index) of grasp ``grasp_index``: drawn before, and kept through, its attempts."""
    rng = child_rng(seed, grasp_index, 0)
    return int(rng.integers(len(config.categories))), int(rng.integers(config.shapes_per_category))


def split_code(config: CorpusConfig, category: int, shape_index: int) -> int:
    """0 train, 1 val, 2 test_unseen_shapes, 3 test_unseen_category."""
    if config.categories[category] == config.held_out_category:
        return SPLIT_CODES["test_unseen_category"]
    if shape_index % config.shape_modulo == config.shape_modulo - 1:
        return SPLIT_CODES["test_unseen_shapes"]
    if shape_index % config.shape_modulo == config.shape_modulo - 2:
        return SPLIT_CODES["val"]
    return SPLIT_CODES["train"]


def corpus_meta(config: CorpusConfig, num_grasps: int, seed: int) -> dict[str, Any]:
    """Root attributes: fixed by (config, grasp count, seed) alone, so every shard writes the same."""
    counts = np.zeros(len(SPLITS), dtype=np.int64)
    for g in range(num_grasps):
        counts[split_code(config, *grasp_object(config, seed, g))] += config.variants_per_grasp
    layout = config.layout(num_grasps)
    return {
        "format_version": FORMAT_VERSION,
        "categories": list(config.categories),
        "held_out_category": config.held_out_category,
        "num_samples": layout.num_samples,
        "num_grasps": num_grasps,
        "variants_per_grasp": config.variants_per_grasp,
        "chunk_grasps": config.chunk_grasps,
        "num_input_points": config.num_input_points,
        "num_object_points": config.num_object_points,
        "seed": seed,
        "config": config.to_dict(),
        "splits": {name: int(c) for name, c in zip(SPLITS, counts)},
    }


class ChunkGenerator:
    """Everything one process reuses across chunks: pybullet client, hand, caches of glass meshes.

    Context manager; ``chunk(c)`` returns the arrays of chunk c and the time spent per stage.
    """

    def __init__(self, config: CorpusConfig, num_grasps: int, seed: int):
        self.config = config
        self.layout = config.layout(num_grasps)
        self.seed = seed
        rig = load_default_rig()
        self.hand = HandModel.from_rig(rig)
        self.spheres = ClearanceSpheres.from_hand(self.hand, rig)
        links = [self.hand.urdf.link(name) for name in self.hand.tree.link_names]
        # The pool is a function of the seed alone, the same in every worker.
        self.pool = LinkSurfacePool.build(links, config.hand_pool_points, child_rng(seed, 2**31))
        self.meshes: dict[str, tuple[trimesh.Trimesh, SurfaceMesh]] = {}
        self.viewer = DepthViewer(config.depth_view) if config.depth_view.enabled else None
        self.sim = GraspSimulator(self.hand, config.grasp, visuals=self.viewer is not None)

    def __enter__(self) -> ChunkGenerator:
        self.sim.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.sim.__exit__(*exc)

    def _mesh(self, spec: Any) -> tuple[trimesh.Trimesh, SurfaceMesh]:
        """The glass's mesh, built once: for its URDF on first use and for sampling its surface."""
        if spec.object_id not in self.meshes:
            mesh = glass_mesh(spec)
            self.meshes[spec.object_id] = (mesh, SurfaceMesh.from_trimesh(mesh))
        return self.meshes[spec.object_id]

    def _noisy_object(
        self,
        palm_from_object: npt.NDArray[np.float64],
        mesh: SurfaceMesh,
        centre: npt.NDArray[np.float64],
        count: int,
        rng: np.random.Generator,
    ) -> npt.NDArray[np.float64]:
        """The noisy object part (count, 3) of one variant, palm frame: the point noise model on fresh
        surface samples, or, with ``depth_view``, the points of a rendered and corrupted depth view
        of the world as the accepted grasp left it."""
        noise = self.config.noise
        if self.viewer is not None:
            return self.viewer.object_points(
                self.sim.client,
                self.sim.object_body,
                centre,
                count,
                noise.view_distance_m,
                noise.refill_jitter_m,
                rng,
            )
        points = transform_points(palm_from_object, mesh.sample(count, rng)[0])
        return apply_noise(points, draw_noise(noise, points.mean(axis=0), rng), noise, rng)

    def chunk(self, chunk: int) -> tuple[dict[str, npt.NDArray[Any]], AttemptStats, dict[str, float]]:
        """Arrays (sample-major) of ``chunk``, its attempt statistics and seconds per stage."""
        config, variants = self.config, self.config.variants_per_grasp
        grasps = self.layout.chunk_grasp_range(chunk)
        count = len(grasps) * variants
        n, m, k = config.num_input_points, config.num_object_points, config.num_object_input_points
        out = {
            "input_points": np.zeros((count, n, 3), np.float32),
            "input_is_object": np.zeros((count, n), bool),
            "object_points": np.zeros((count, m, 3), np.float32),
            "category": np.zeros(count, np.int16),
            "shape_index": np.zeros(count, np.int32),
            "split": np.zeros(count, np.uint8),
            "grasp_index": np.zeros(count, np.int64),
        }
        stats = AttemptStats()
        seconds = {"sampling": 0.0, "noise": 0.0}
        self.sim.reset()
        for row, g in enumerate(grasps):
            category, first_shape = grasp_object(config, self.seed, g)
            for redraw in range(config.object_redraws + 1):
                # A glass this hand cannot hold is swapped for another of the same category and
                # split (same shape index modulo shape_modulo), so the split counts stay known.
                shape = (first_shape + redraw * config.shape_modulo) % config.shapes_per_category
                spec = sample_glass(config.categories[category], shape, self.seed)
                try:
                    glass_trimesh = self._mesh(spec)[0]
                    grasp = synthesize_grasp(
                        self.sim, self.spheres, spec, self.seed, g, stats, redraw=redraw, mesh=glass_trimesh
                    )
                    break
                except ConfigError:
                    if redraw == config.object_redraws:
                        raise
            began = time.perf_counter()
            mesh = self._mesh(spec)[1]
            link_poses = self.hand.link_poses(grasp.q_hand[None])[0]
            truth = transform_points(grasp.palm_from_object, mesh.sample(m, child_rng(self.seed, g, 2))[0])
            rows = slice(row * variants, (row + 1) * variants)
            out["object_points"][rows] = truth.astype(np.float32)
            out["category"][rows], out["shape_index"][rows] = category, shape
            out["split"][rows], out["grasp_index"][rows] = split_code(config, category, shape), g
            for v in range(variants):
                rng = child_rng(self.seed, g, 3, v)
                hand_points = self.pool.sample(link_poses, n - k, rng)
                noise_began = time.perf_counter()
                object_points = self._noisy_object(grasp.palm_from_object, mesh, truth.mean(axis=0), k, rng)
                seconds["noise"] += time.perf_counter() - noise_began
                # Shuffle so that a point's position in the cloud says nothing about its label.
                order = rng.permutation(n)
                cloud = np.concatenate([hand_points, object_points])[order]
                out["input_points"][row * variants + v] = cloud.astype(np.float32)
                out["input_is_object"][row * variants + v] = order >= n - k
            seconds["sampling"] += time.perf_counter() - began
        seconds["sampling"] -= seconds["noise"]
        return out, stats, seconds


def _process_chunks(
    out: Path, config: CorpusConfig, num_grasps: int, seed: int, chunks: Any, report: Any
) -> None:
    """Generate and write the chunks it takes from ``chunks`` (a queue or a list), reporting each."""
    layout = config.layout(num_grasps)
    with ChunkGenerator(config, num_grasps, seed) as generator:
        for chunk in iter(chunks.get, None) if hasattr(chunks, "get") else chunks:
            arrays, stats, seconds = generator.chunk(chunk)
            began = time.perf_counter()
            write_chunk(out, layout, chunk, arrays)
            seconds["writing"] = time.perf_counter() - began
            report((chunk, len(layout.chunk_grasp_range(chunk)), stats, seconds))


def _worker(
    out: Path, config_dict: dict[str, Any], num_grasps: int, seed: int, tasks: Any, results: Any
) -> None:
    try:
        _process_chunks(out, CorpusConfig.from_dict(config_dict), num_grasps, seed, tasks, results.put)
    except Exception as error:  # noqa: BLE001 - forwarded to the parent, which re-raises it
        results.put(("error", f"{type(error).__name__}: {error}"))
        raise


def generate_corpus(
    out: Path,
    config: CorpusConfig,
    num_grasps: int,
    seed: int = 0,
    workers: int = 1,
    shard_index: int = 0,
    num_shards: int = 1,
    resume: bool = False,
    progress: Callable[[int], None] | None = None,
) -> CorpusSummary:
    """Generate this shard's chunks of the corpus at ``out`` (created, or joined when it exists).

    ``progress`` is called with the number of grasps each finished chunk added. Without ``resume``
    a shard whose chunks are already (partly) written is refused; with it, done chunks are skipped.
    """
    began = time.perf_counter()
    out = Path(out)
    if num_grasps < 1:
        raise ConfigError("num_grasps", f"{num_grasps}, expected >= 1")
    if workers < 1:
        raise ConfigError("workers", f"{workers}, expected >= 1")
    if num_shards < 1 or not 0 <= shard_index < num_shards:
        raise ConfigError(
            "shard_index", f"{shard_index} of {num_shards} shards, expected 0 <= index < shards"
        )
    layout = config.layout(num_grasps)
    create_corpus(out, layout, corpus_meta(config, num_grasps, seed))
    done = done_chunks(out, layout)
    mine = [c for c in range(layout.num_chunks) if c % num_shards == shard_index]
    already = [c for c in mine if done[c]]
    if already and not resume:
        raise ConfigError(
            "resume",
            f"{out.name} already holds {len(already)} of this shard's {len(mine)} chunks, "
            "expected --resume to continue it",
        )
    todo = [c for c in mine if not done[c]]
    logger.info(
        "corpus %s: shard %d/%d, %d chunks to write, %d done, %d workers",
        out,
        shard_index,
        num_shards,
        len(todo),
        len(already),
        workers,
    )
    total = AttemptStats()
    seconds = {"sampling": 0.0, "noise": 0.0, "writing": 0.0}
    written = 0

    def collect(message: Any) -> None:
        nonlocal written
        if message[0] == "error":
            raise RuntimeError(f"corpus worker failed: {message[1]}")
        _, grasps, stats, chunk_seconds = message
        total.add(stats)
        for key in seconds:
            seconds[key] += chunk_seconds[key]
        written += grasps * config.variants_per_grasp
        if progress is not None:
            progress(grasps)

    processes = min(workers, len(todo))
    if processes <= 1:
        _process_chunks(out, config, num_grasps, seed, todo, collect)
    else:
        # The parent is one of the workers: it has its imports loaded and starts at once, while each
        # spawned process takes 2-3 s to start.
        context = multiprocessing.get_context("spawn")  # no inherited pybullet or torch state
        tasks, results = context.Queue(), context.Queue()
        for chunk in todo:
            tasks.put(chunk)
        for _ in range(processes):
            tasks.put(None)
        pool = [
            context.Process(
                target=_worker, args=(out, config.to_dict(), num_grasps, seed, tasks, results), daemon=True
            )
            for _ in range(processes - 1)
        ]
        for process in pool:
            process.start()
        remaining = len(todo)

        def report(message: Any) -> None:
            nonlocal remaining
            while True:  # the spawned workers' chunks that finished meanwhile, then the parent's own
                collect(message)
                remaining -= 1
                try:
                    message = results.get_nowait()
                except queue.Empty:
                    return

        try:
            _process_chunks(out, config, num_grasps, seed, tasks, report)
            while remaining:
                try:
                    message = results.get(timeout=1.0)
                except queue.Empty:
                    if not any(process.is_alive() for process in pool):
                        raise RuntimeError("corpus workers exited before finishing their chunks") from None
                    continue
                collect(message)
                remaining -= 1
        finally:
            for process in pool:
                process.join(timeout=5)
                if process.is_alive():
                    process.terminate()
    summary = CorpusSummary(
        accepted_grasps=total.accepted,
        attempts=total.attempts,
        acceptance_rate=total.accepted / total.attempts if total.attempts else 0.0,
        samples_written=written,
        chunks_written=len(todo),
        chunks_skipped=len(already),
        rejected={reason: total.rejected[reason] for reason in REJECTIONS},
        physics_s=total.physics_s,
        sampling_s=seconds["sampling"],
        noise_s=seconds["noise"],
        writing_s=seconds["writing"],
        total_s=time.perf_counter() - began,
    )
    logger.info(
        "corpus %s: %d grasps accepted of %d attempts (%.1f%%), %d samples in %.1f s",
        out,
        summary.accepted_grasps,
        summary.attempts,
        100 * summary.acceptance_rate,
        written,
        summary.total_s,
    )
    return summary
