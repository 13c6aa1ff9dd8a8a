"""A Rerun view of the pre-training network's reconstructions: what it saw, what it was asked to
recover, what it recovered.

Examples::

    from transdex.viz.recon_view import write_recon_view, write_recon_frame_view
    write_recon_view("runs/pre/checkpoint.pt", "corpus.zarr", [2, 13, 15], "recon.rrd")      # corpus samples
    write_recon_frame_view("runs/pre/checkpoint.pt", "pour.zarr", 40, "recon_real.rrd")      # a real frame

Each sample is reconstructed exactly as ``transdex eval recon`` does it (same subsampling, unit-sphere
frame, masks, queries and seeds per corpus row), so the CD-L2 shown is the one in its report. A sample
gets its own 3-D view (``sample_<row>``), in the input's unit-sphere frame, with three columns:

1. ``input``: the full hand-object cloud (grey) and, for corpus samples, its noisy object points (red);
2. ``patches``: the points of the visible patches (blue) and of the masked ones (orange);
3. ``output``: the reconstruction (kept queries after FPS) coloured by confidence (viridis from the
   threshold to 1) and, for corpus samples, the ground-truth object points (green).

``scores/table`` (Markdown) and ``scores/cd_l2`` (bar chart) give the CD-L2 of every sample.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import rerun as rr
import torch

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError
from transdex import keys
from transdex.evaluation.metrics import chamfer_l2, f_score
from transdex.evaluation.recon import ReconEvalConfig, SampleScore, reconstruct
from transdex.geometry.grouping import batched_farthest_point_sample, gather_points, knn_indices
from transdex.models.reconstruction import ReconstructionNetwork, random_visible
from transdex.training.corpus_dataset import Corpus, normalize_input
from transdex.training.pretrain import load_network
from transdex.viz.blueprints import COLUMN_CENTRE, recon_blueprint
from transdex.viz.recording import open_recording, recording_id, scalar_colors

logger = logging.getLogger(__name__)

COLUMN_SPACING = COLUMN_CENTRE  # normalised units between the three columns (the input lies in the unit ball)
INPUT_COLOR = (150, 150, 150)
NOISY_OBJECT_COLOR = (220, 60, 50)
VISIBLE_COLOR = (60, 120, 230)
MASKED_COLOR = (245, 150, 40)
GROUND_TRUTH_COLOR = (60, 190, 90)
RADIUS = 0.025  # normalised units


@dataclass(frozen=True)
class ReconSample:
    """One reconstructed input, all points in the unit-sphere frame of its subsampled input."""

    name: str  # entity name: sample_<row> or frame_<index>
    title: str  # view title, with the CD-L2 when there is a ground truth
    input_points: npt.NDArray[np.float32]  # (n, 3) the network's input
    visible: npt.NDArray[np.bool_]  # (n,) in a visible patch
    masked: npt.NDArray[np.bool_]  # (n,) in a masked patch only
    reconstruction: npt.NDArray[np.float32]  # (r, 3) kept queries after FPS
    confidence: npt.NDArray[np.float32]  # (r,) sigmoid of their logits
    noisy_object_points: npt.NDArray[np.float32] | None  # (o, 3) the input's object points, noise and all
    ground_truth: npt.NDArray[np.float32] | None  # (m, 3) clean object points
    score: SampleScore | None


@dataclass(frozen=True)
class ReconView:
    """What ``write_recon_view`` wrote: the file and each sample's score (as ``transdex eval recon``)."""

    path: Path
    mask_ratio: float
    scores: list[SampleScore]


def _patch_membership(
    network: ReconstructionNetwork, points: torch.Tensor, visible: torch.Tensor
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """(in a visible patch, in a masked patch only) per input point (n,), with the encoder's grouping."""
    config = network.config
    centers = gather_points(points, batched_farthest_point_sample(points, config.num_groups))  # (1, c, 3)
    members = knn_indices(points, centers, config.group_size)[0].cpu().numpy()  # (c, k), as group_patches
    is_visible = np.zeros(config.num_groups, dtype=bool)
    is_visible[visible[0].cpu().numpy()] = True
    in_visible = np.zeros(points.shape[1], dtype=bool)
    in_visible[members[is_visible].ravel()] = True
    in_masked = np.zeros(points.shape[1], dtype=bool)
    in_masked[members[~is_visible].ravel()] = True
    return in_visible, in_masked & ~in_visible


@torch.no_grad()
def reconstruct_sample(
    network: ReconstructionNetwork,
    points: npt.NDArray[np.float32],
    mask_ratio: float,
    config: ReconEvalConfig,
    rng: np.random.Generator,
    generator: torch.Generator,
    device: str,
) -> tuple[
    npt.NDArray[np.float32], int, npt.NDArray[np.float32], npt.NDArray[np.bool_], npt.NDArray[np.bool_]
]:
    """``evaluation.recon.reconstruct`` (points (r, 3), queries kept) plus what it does not return: the
    confidence (r,) of each reconstructed point and the patch membership (n,) of each input point.

    The masks come from ``generator``: copies of its state replay the very mask the reconstruction used.
    """
    state = generator.get_state()
    prediction, kept = reconstruct(network, points, mask_ratio, config, rng, generator, device)
    tensor = torch.from_numpy(points)[None].to(device)
    visible = random_visible(
        1, network.config.num_groups, mask_ratio, torch.Generator().set_state(state), tensor.device
    )
    visible_points, masked_points = _patch_membership(network, tensor, visible)
    confidence = np.zeros(0, dtype=np.float32)
    if len(prediction):
        logits = network.decode(
            tensor,
            torch.from_numpy(prediction)[None].to(device),
            mask_ratio,
            generator=torch.Generator().set_state(state),
            chunk=config.query_chunk,
        )[0]
        confidence = torch.sigmoid(logits).cpu().numpy().astype(np.float32)
    return prediction.astype(np.float32), kept, confidence, visible_points, masked_points


def _sample_generators(config: ReconEvalConfig, row: int) -> tuple[np.random.Generator, torch.Generator]:
    # The per-row seeds of evaluation.recon._score_rows: the same row gives the same reconstruction there.
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, int(row)]))
    return rng, torch.Generator().manual_seed(config.seed * 1_000_003 + int(row))


def _check_ratio(ratio: float) -> float:
    if not 0 <= ratio < 1:
        raise ConfigError("mask_ratio", f"{ratio}, expected in [0, 1)")
    return float(ratio)


def _digest(path: Path) -> str:
    with path.open("rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def write_recon_view(
    checkpoint: str | Path,
    corpus_path: str | Path,
    indices: Sequence[int],
    out_rrd: str | Path,
    mask_ratio: float | None = None,
    *,
    config: ReconEvalConfig = ReconEvalConfig(),
    device: str = "cpu",
) -> ReconView:
    """Reconstruct corpus rows ``indices`` with a pre-training checkpoint and write their view to ``out_rrd``.

    ``mask_ratio`` None: the model's evaluation ratio (0.7). ``config``: queries, threshold and seed,
    as for ``transdex eval recon``.
    """
    checkpoint = Path(checkpoint)
    network, run_config, _ = load_network(checkpoint, device)
    ratio = _check_ratio(run_config.model.eval_mask_ratio if mask_ratio is None else mask_ratio)
    corpus = Corpus.open(corpus_path)
    rows = [int(i) for i in indices]
    if not rows:
        raise ConfigError("indices", "empty, expected at least one corpus row")
    outside = [row for row in rows if not 0 <= row < corpus.num_samples]
    if outside:
        raise ConfigError(
            "indices", f"row {outside[0]}, expected 0 <= row < {corpus.num_samples} ({corpus.path.name})"
        )
    samples = []
    for row in rows:
        inputs, objects = corpus.read(np.array([row]))
        is_object = np.asarray(corpus.samples["input_is_object"][row], dtype=bool)
        rng, generator = _sample_generators(config, row)
        points, ground_truth, centre, scale = normalize_input(
            inputs[0], objects[0], run_config.data.num_input_points, rng
        )
        prediction, kept, confidence, visible, masked = reconstruct_sample(
            network, points, ratio, config, rng, generator, device
        )
        category = corpus.categories[int(corpus.category[row])]
        if len(prediction):
            score = SampleScore(
                row,
                category,
                chamfer_l2(prediction, ground_truth),
                f_score(prediction, ground_truth, config.fscore_threshold).f_score,
                kept,
            )
            title = f"row {row} ({category}): CD-L2 {score.cd_l2:.3g}"
        else:
            score = SampleScore(row, category, float("nan"), float("nan"), 0)
            title = f"row {row} ({category}): empty reconstruction"
        noisy = ((inputs[0][is_object] - centre) / scale).astype(np.float32)
        samples.append(
            ReconSample(
                f"sample_{row}",
                title,
                points,
                visible,
                masked,
                prediction,
                confidence,
                noisy,
                ground_truth,
                score,
            )
        )
    identity = recording_id("recon", _digest(checkpoint), corpus.path.name, rows, ratio, config)
    path = _write(out_rrd, identity, samples, config.threshold)
    logger.info("reconstruction view of %d corpus samples at mask ratio %.2f", len(rows), ratio)
    return ReconView(path, ratio, [s.score for s in samples if s.score is not None])


def write_recon_frame_view(
    checkpoint: str | Path,
    dataset_path: str | Path,
    frame: int,
    out_rrd: str | Path,
    mask_ratio: float | None = None,
    *,
    config: ReconEvalConfig = ReconEvalConfig(),
    device: str = "cpu",
) -> ReconView:
    """Reconstruct the ``hand_object_cloud`` of dataset frame ``frame`` (real-world input, no ground truth)."""
    checkpoint = Path(checkpoint)
    network, run_config, _ = load_network(checkpoint, device)
    ratio = _check_ratio(run_config.model.eval_mask_ratio if mask_ratio is None else mask_ratio)
    reader = DatasetReader.open(dataset_path)
    if not 0 <= frame < reader.num_frames:
        raise ConfigError("frame", f"{frame}, expected 0 <= frame < {reader.num_frames} ({reader.path.name})")
    cloud = np.asarray(reader.data[keys.HAND_OBJECT_CLOUD][frame], dtype=np.float32)
    needed = run_config.data.num_input_points
    if len(cloud) < needed:
        raise ConfigError(
            "frame",
            f"{keys.HAND_OBJECT_CLOUD} has {len(cloud)} points, expected >= {needed} "
            "(the checkpoint's num_input_points)",
        )
    rng, generator = _sample_generators(config, frame)
    points, _, _, _ = normalize_input(cloud, np.zeros((0, 3), np.float32), needed, rng)
    prediction, _, confidence, visible, masked = reconstruct_sample(
        network, points, ratio, config, rng, generator, device
    )
    sample = ReconSample(
        f"frame_{frame}",
        f"{reader.path.name} frame {frame}: {len(prediction)} points",
        points,
        visible,
        masked,
        prediction,
        confidence,
        None,
        None,
        None,
    )
    identity = recording_id("recon_frame", _digest(checkpoint), reader.path.name, frame, ratio, config)
    path = _write(out_rrd, identity, [sample], config.threshold)
    return ReconView(path, ratio, [])


def _write(out_rrd: str | Path, identity: str, samples: list[ReconSample], threshold: float) -> Path:
    scored = [s for s in samples if s.score is not None]
    blueprint = recon_blueprint(
        [s.name for s in samples], [s.title for s in samples], with_scores=bool(scored)
    )
    out_rrd = Path(out_rrd)
    with open_recording(out_rrd, identity, blueprint):
        for sample in samples:
            log_recon_sample(sample, threshold)
        if scored:
            log_scores(scored)
    return out_rrd


def log_recon_sample(sample: ReconSample, threshold: float) -> None:
    """The three columns of one sample (input, patches, output), static."""
    root = sample.name
    for column, offset in (("input", 0.0), ("patches", COLUMN_SPACING), ("output", 2 * COLUMN_SPACING)):
        rr.log(f"{root}/{column}", rr.Transform3D(translation=[offset, 0.0, 0.0]), static=True)
    rr.log(
        f"{root}/input/{keys.HAND_OBJECT_CLOUD}",
        rr.Points3D(sample.input_points, colors=INPUT_COLOR, radii=RADIUS),
        static=True,
    )
    if sample.noisy_object_points is not None:
        rr.log(
            f"{root}/input/noisy_object_points",
            rr.Points3D(sample.noisy_object_points, colors=NOISY_OBJECT_COLOR, radii=RADIUS * 0.8),
            static=True,
        )
    rr.log(
        f"{root}/patches/visible",
        rr.Points3D(sample.input_points[sample.visible], colors=VISIBLE_COLOR, radii=RADIUS),
        static=True,
    )
    rr.log(
        f"{root}/patches/masked",
        rr.Points3D(sample.input_points[sample.masked], colors=MASKED_COLOR, radii=RADIUS),
        static=True,
    )
    rr.log(
        f"{root}/output/reconstruction",
        rr.Points3D(
            sample.reconstruction, colors=scalar_colors(sample.confidence, threshold, 1.0), radii=RADIUS
        ),
        static=True,
    )
    if sample.ground_truth is not None:
        rr.log(
            f"{root}/output/ground_truth",
            rr.Points3D(sample.ground_truth, colors=GROUND_TRUTH_COLOR, radii=RADIUS * 0.6),
            static=True,
        )


def log_scores(samples: list[ReconSample]) -> None:
    """The CD-L2 of every sample as a Markdown table and a bar chart (in the order shown), static."""
    lines = ["| sample | category | CD-L2 | F-score | queries kept |", "|---|---|---|---|---|"]
    lines += [
        f"| {s.score.row} | {s.score.category} | {s.score.cd_l2:.4g} | {s.score.f_score:.3f} | {s.score.num_kept} |"
        for s in samples
    ]
    rr.log("scores/table", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)
    rr.log("scores/cd_l2", rr.BarChart([s.score.cd_l2 for s in samples]), static=True)
