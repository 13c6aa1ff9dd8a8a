"""Reconstruction quality of a pre-trained network on a corpus split (paper, "Effectiveness of Point
Cloud Reconstruction Pre-training").

Examples (through the CLI):
    transdex eval recon --checkpoint runs/pre/checkpoint.pt --corpus corpus.zarr --split test
    transdex eval recon --checkpoint runs/pre/checkpoint.pt --corpus corpus.zarr --split val --mask-ratio 0.5 --json

Per sample: the input is subsampled and normalised exactly as in training (unit sphere of the
input), patches are masked at ``mask_ratio``, ``num_queries`` uniform queries in the padded box of
the input are decoded, those with sigmoid > ``threshold`` are kept and FPS'd to ``num_points``: that
is P_rec. CD-L2 (``metrics.chamfer_l2``) and the F-score are taken against all ground-truth object
points in the same normalised frame (the input in the unit ball, inside [-1, 1]^3). A sample with no
query above the threshold has no reconstruction: it is counted in ``num_empty`` and left out of the
means. Outputs: ``report.md``, ``report.json`` and ``mask_sweep.png`` (CD-L2 and F-score against the
mask ratio) in ``out_dir``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from formats.atomic import write_bytes_atomic, write_text_atomic
from formats.errors import ConfigError
from transdex.corpus.queries import padded_box, uniform_in_box
from transdex.evaluation.metrics import chamfer_l2, f_score
from transdex.geometry.fps import farthest_point_sample
from transdex.models.reconstruction import ReconstructionNetwork
from transdex.training.corpus_dataset import Corpus, normalize_input
from transdex.training.metrics import new_figure, png_bytes
from transdex.training.pretrain import load_network

logger = logging.getLogger(__name__)

DEFAULT_SWEEP = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


@dataclass(frozen=True)
class ReconEvalConfig:
    """How a reconstruction is made and scored (defaults: the authors' metric, docs/sources.md)."""

    num_queries: int = 100_000  # authors: 100k uniform queries
    threshold: float = 0.45  # authors: keep sigmoid > 0.45
    num_points: int = 1000  # authors: FPS of the kept queries to 1000 points
    fscore_threshold: float = (
        0.05  # normalised units: about one point spacing of 1000 points on these objects
    )
    box_padding: float = (
        0.1  # of the input's extent, per side (the object may stick out of the visible input)
    )
    sweep_ratios: tuple[float, ...] = DEFAULT_SWEEP
    max_samples: int | None = None  # first rows of the split only (quick looks)
    seed: int = 0  # masks and queries of every sample derive from (seed, row)
    query_chunk: int = 16384  # queries decoded at once (memory, not results)

    def __post_init__(self) -> None:
        if self.num_queries < 1:
            raise ConfigError("num_queries", f"{self.num_queries}, expected >= 1")
        if not 0 < self.threshold < 1:
            raise ConfigError("threshold", f"{self.threshold}, expected in (0, 1)")
        if any(not 0 <= r < 1 for r in self.sweep_ratios):
            raise ConfigError("sweep_ratios", f"{self.sweep_ratios}, expected ratios in [0, 1)")


@dataclass(frozen=True)
class SampleScore:
    row: int
    category: str
    cd_l2: float  # nan when the reconstruction is empty
    f_score: float
    num_kept: int  # queries above the threshold


@dataclass(frozen=True)
class GroupScore:
    """Means over a group of samples (non-empty reconstructions only)."""

    count: int
    num_empty: int
    cd_l2: float
    f_score: float


@dataclass(frozen=True)
class ReconReport:
    """What ``evaluate_recon`` measured; ``to_dict`` is the CLI's ``--json`` object."""

    checkpoint: Path
    split: str
    mask_ratio: float
    steps_trained: int
    overall: GroupScore
    per_category: dict[str, GroupScore]
    held_out_category: str
    held_out: GroupScore | None
    sweep: list[dict[str, float]]
    samples: list[SampleScore] = field(repr=False)
    report_path: Path | None = None
    json_path: Path | None = None
    plot_path: Path | None = None

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        return json.loads(json.dumps(out, default=str))


def _group(scores: list[SampleScore]) -> GroupScore:
    good = [s for s in scores if not np.isnan(s.cd_l2)]
    return GroupScore(
        count=len(scores),
        num_empty=len(scores) - len(good),
        cd_l2=float(np.mean([s.cd_l2 for s in good])) if good else float("nan"),
        f_score=float(np.mean([s.f_score for s in good])) if good else float("nan"),
    )


@torch.no_grad()
def reconstruct(
    network: ReconstructionNetwork,
    input_points: np.ndarray,
    mask_ratio: float,
    config: ReconEvalConfig,
    rng: np.random.Generator,
    generator: torch.Generator,
    device: str = "cpu",
) -> tuple[np.ndarray, int]:
    """(P_rec (<= num_points, 3), number of queries kept) for one normalised input (n, 3)."""
    low, high = padded_box(input_points, config.box_padding)
    queries = uniform_in_box(low, high, config.num_queries, rng)
    logits = network.decode(
        torch.from_numpy(input_points)[None].to(device),
        torch.from_numpy(queries)[None].to(device),
        mask_ratio,
        generator=generator,
        chunk=config.query_chunk,
    )[0]
    kept = queries[(torch.sigmoid(logits) > config.threshold).cpu().numpy()]
    if len(kept) > config.num_points:
        kept_fps = kept[farthest_point_sample(kept, config.num_points, start_index=0)]
        return kept_fps, len(kept)
    return kept, len(kept)


def _score_rows(
    network: ReconstructionNetwork,
    corpus: Corpus,
    rows: np.ndarray,
    num_input_points: int,
    mask_ratio: float,
    config: ReconEvalConfig,
    device: str,
    progress: Callable[[int, int], None] | None,
) -> list[SampleScore]:
    scores = []
    for i, row in enumerate(rows):
        inputs, objects = corpus.read(np.array([row]))
        rng = np.random.default_rng(np.random.SeedSequence([config.seed, int(row)]))
        points, gt, _, _ = normalize_input(inputs[0], objects[0], num_input_points, rng)
        generator = torch.Generator().manual_seed(config.seed * 1_000_003 + int(row))
        pred, kept = reconstruct(network, points, mask_ratio, config, rng, generator, device)
        name = corpus.categories[int(corpus.category[row])]
        if len(pred) == 0:
            scores.append(SampleScore(int(row), name, float("nan"), float("nan"), 0))
        else:
            scores.append(
                SampleScore(
                    int(row),
                    name,
                    chamfer_l2(pred, gt),
                    f_score(pred, gt, config.fscore_threshold).f_score,
                    kept,
                )
            )
        if progress is not None:
            progress(i + 1, len(rows))
    return scores


def evaluate_recon(
    checkpoint: str | Path,
    corpus_path: str | Path,
    split: str = "test",
    mask_ratio: float | None = None,
    *,
    config: ReconEvalConfig = ReconEvalConfig(),
    sweep: bool = True,
    out_dir: str | Path | None = None,
    device: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
) -> ReconReport:
    """Score reconstructions of ``split`` at ``mask_ratio`` (None: the model's eval ratio, 0.7), plus a sweep.

    Writes ``report.md``, ``report.json`` and ``mask_sweep.png`` to ``out_dir`` (default: beside the
    checkpoint, ``recon_<split>/``) and returns the same numbers.
    """
    checkpoint = Path(checkpoint)
    network, run_config, steps = load_network(checkpoint, device)
    ratio = run_config.model.eval_mask_ratio if mask_ratio is None else mask_ratio
    if not 0 <= ratio < 1:
        raise ConfigError("mask_ratio", f"{ratio}, expected in [0, 1)")
    corpus = Corpus.open(corpus_path)
    rows = corpus.indices(split)[: config.max_samples]
    if len(rows) == 0:
        raise ConfigError("split", f"{split!r} has no samples in {corpus.path.name}, expected at least one")
    n_in = run_config.data.num_input_points
    logger.info("evaluating reconstruction on %d %s samples at mask ratio %.2f", len(rows), split, ratio)
    scores = _score_rows(network, corpus, rows, n_in, ratio, config, device, progress)
    sweep_rows = []
    for r in config.sweep_ratios if sweep else ():
        at = (
            scores
            if abs(r - ratio) < 1e-9
            else _score_rows(network, corpus, rows, n_in, r, config, device, None)
        )
        g = _group(at)
        sweep_rows.append({"mask_ratio": r, "cd_l2": g.cd_l2, "f_score": g.f_score, "num_empty": g.num_empty})
    per_category = {
        name: _group([s for s in scores if s.category == name])
        for name in sorted({s.category for s in scores})
    }
    held_name = corpus.held_out_category
    report = ReconReport(
        checkpoint=checkpoint,
        split=split,
        mask_ratio=ratio,
        steps_trained=steps,
        overall=_group(scores),
        per_category=per_category,
        held_out_category=held_name,
        held_out=per_category.get(held_name),
        sweep=sweep_rows,
        samples=scores,
    )
    out = Path(out_dir) if out_dir is not None else checkpoint.parent / f"recon_{split}"
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "report_path": out / "report.md",
        "json_path": out / "report.json",
        "plot_path": out / "mask_sweep.png" if sweep_rows else None,
    }
    report = ReconReport(**{**report.__dict__, **paths})
    if sweep_rows:
        write_bytes_atomic(paths["plot_path"], _sweep_png(sweep_rows))
    write_text_atomic(paths["report_path"], render_markdown(report, config))
    write_text_atomic(paths["json_path"], json.dumps(report.to_dict(), indent=2) + "\n")
    logger.info(
        "CD-L2 %.4g, F-score %.3f over %d samples", report.overall.cd_l2, report.overall.f_score, len(rows)
    )
    return report


def render_markdown(report: ReconReport, config: ReconEvalConfig) -> str:
    """The Markdown report: overall, per category (held-out marked), mask-ratio sweep."""

    def row(name: str, g: GroupScore) -> str:
        return f"| {name} | {g.count} | {g.num_empty} | {g.cd_l2:.4g} | {g.f_score:.3f} |"

    lines = [
        f"# Reconstruction: {report.split} split",
        "",
        f"Checkpoint `{report.checkpoint}` ({report.steps_trained} steps), mask ratio {report.mask_ratio:.2f}, "
        f"{config.num_queries} queries kept above {config.threshold}, FPS to {config.num_points} points. "
        f"CD-L2 and F-score (at {config.fscore_threshold}) in the input's unit-sphere frame.",
        "",
        "| group | samples | empty | CD-L2 | F-score |",
        "|---|---|---|---|---|",
        row("all", report.overall),
    ]
    for name, g in report.per_category.items():
        lines.append(row(f"{name} (held out)" if name == report.held_out_category else name, g))
    if report.sweep:
        lines += [
            "",
            "## Mask-ratio sweep",
            "",
            "| mask ratio | CD-L2 | F-score | empty |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {s['mask_ratio']:.1f} | {s['cd_l2']:.4g} | {s['f_score']:.3f} | {s['num_empty']} |"
            for s in report.sweep
        ]
        lines += ["", "![CD-L2 and F-score against the mask ratio](mask_sweep.png)"]
    return "\n".join(lines) + "\n"


def _sweep_png(sweep: list[dict[str, float]]) -> bytes:
    figure = new_figure(8, 3)
    ratios = [s["mask_ratio"] for s in sweep]
    for i, key in enumerate(("cd_l2", "f_score")):
        axis = figure.add_subplot(1, 2, i + 1)
        axis.plot(ratios, [s[key] for s in sweep], marker="o")
        axis.set_xlabel("mask ratio")
        axis.set_title({"cd_l2": "CD-L2 (normalised)", "f_score": "F-score"}[key])
    figure.subplots_adjust(wspace=0.3, bottom=0.18)
    return png_bytes(figure)
