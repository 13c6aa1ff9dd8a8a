"""Pre-training of the reconstruction network on ``corpus.zarr``, and export of its encoder.

Examples (through the CLI, which calls these functions):
    transdex train pretrain --corpus corpus.zarr --out runs/pre --preset cpu --max-steps 200
    transdex train pretrain --corpus corpus.zarr --out runs/pre --resume

A run folder holds ``config.json`` (the full ``PretrainConfig``), ``metrics.jsonl``, ``curves.png``,
``checkpoint.pt`` (latest, atomic; rebuilds network, optimizer and data order) and ``encoder.pt``
(the encoder alone, for the policy).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from formats.errors import ConfigError
from transdex.checkpoint import load_checkpoint
from transdex.config import config_from_dict, config_to_dict, run_config, save_config
from transdex.corpus.queries import QueryConfig
from transdex.models import reconstruction
from transdex.models.reconstruction import ReconstructionConfig, ReconstructionNetwork
from transdex.training.corpus_dataset import Corpus, CorpusDataConfig, PretrainBatches
from transdex.training.loop import (
    CHECKPOINT_NAME,
    DistContext,
    LoopConfig,
    OptimConfig,
    ProgressFn,
    StepResult,
    distributed,
    train_loop,
)

logger = logging.getLogger(__name__)

PRETRAIN_KIND = "pretrain_run"
ENCODER_NAME = "encoder.pt"


@dataclass(frozen=True)
class PretrainConfig:
    """Everything a pre-training run depends on, saved as ``config.json`` and inside checkpoints."""

    model: ReconstructionConfig = field(default_factory=ReconstructionConfig)
    data: CorpusDataConfig = field(default_factory=CorpusDataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)

    def __post_init__(self) -> None:
        if self.model.num_points != self.data.num_input_points:
            raise ConfigError(
                "model.num_points",
                f"{self.model.num_points} != data.num_input_points="
                f"{self.data.num_input_points}, expected the same number",
            )


def paper() -> PretrainConfig:
    """The authors' settings: 384-d x 12 encoder, 1000 + 7200 queries, focal + MoCo, AdamW 5e-4 (docs/sources.md)."""
    return PretrainConfig(
        model=reconstruction.paper(),
        data=CorpusDataConfig(),
        optim=OptimConfig(lr=5e-4, weight_decay=0.05, warmup_steps=1000),
        loop=LoopConfig(total_steps=100_000, batch_size=32, log_every=50, checkpoint_every=1000),
    )


def cpu() -> PretrainConfig:
    """Under an hour on 2 CPU cores: 192-d x 4 encoder, 256 + 1792 queries, 2500 steps of 16.

    Measured on 2 idle cores with the 100k-sample corpus: 15.4 samples/s, the whole schedule in 43 min
    (docs/pretraining.md); 1000 steps, the earlier schedule, left half the hour unused.
    """
    return PretrainConfig(
        model=reconstruction.cpu(),
        data=CorpusDataConfig(queries=QueryConfig(num_positive=256, num_negative=1792)),
        # 3e-4, not 1e-3: at 1e-3 the cls feature collapses as the warm-up ends even with lambda
        # 0.1; at 3e-4 its spread over clouds is 34% of its norm (1.6% before) and CD-L2 at
        # step 300 is the same within 40 samples' noise (3.15e-2 vs 3.01e-2; docs/pretraining.md).
        optim=OptimConfig(lr=3e-4, warmup_steps=50),
        loop=LoopConfig(total_steps=2500, batch_size=16, log_every=10, checkpoint_every=250),
    )


PRESETS = {"paper": paper, "cpu": cpu}


def preset(name: str) -> PretrainConfig:
    """The named preset (``paper`` or ``cpu``)."""
    if name not in PRESETS:
        raise ConfigError("preset", f"{name!r}, expected one of {', '.join(PRESETS)}")
    return PRESETS[name]()


@dataclass(frozen=True)
class PretrainSummary:
    """What a call of ``train_pretrain`` did; ``to_dict`` is the CLI's ``--json`` object."""

    run_dir: Path
    start_step: int
    step: int
    total_steps: int
    last_metrics: dict[str, float]
    samples_per_s: float
    weights_sha256: str
    config_path: Path
    checkpoint_path: Path
    metrics_path: Path
    plot_path: Path
    encoder_path: Path | None

    def to_dict(self) -> dict[str, Any]:
        return {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}


def train_pretrain(
    config: PretrainConfig | None,
    corpus_path: str | Path,
    run_dir: str | Path,
    *,
    max_steps: int | None = None,
    resume: bool = False,
    progress: ProgressFn | None = None,
    device: str = "cpu",
) -> PretrainSummary:
    """Train (or resume) a pre-training run in ``run_dir`` on ``corpus_path``; export the encoder at the end.

    ``config`` None on resume reuses ``run_dir/config.json``; a config that differs from the run's
    raises ``ConfigError``. ``max_steps`` stops early without changing the schedule. Under torchrun
    each process calls this same function (rank 0 writes the files).
    """
    run_dir = Path(run_dir)
    config, config_path = run_config(PretrainConfig, config, run_dir, resume)
    corpus = Corpus.open(corpus_path)
    batches = PretrainBatches(corpus, config.data, config.loop.batch_size, config.loop.seed)
    with distributed(device) as ctx:
        if ctx.is_main:
            run_dir.mkdir(parents=True, exist_ok=True)
            if not resume:
                save_config(config, config_path)
        model = ReconstructionNetwork(config.model, generator=torch.Generator().manual_seed(config.loop.seed))
        logger.info(
            "pre-training %.2fM parameters on %d training samples of %s, rank %d/%d",
            sum(p.numel() for p in model.parameters() if p.requires_grad) / 1e6,
            len(batches.train_rows),
            corpus.path.name,
            ctx.rank,
            ctx.world_size,
        )
        loop_summary = train_loop(
            model,
            _step_fn(batches, ctx),
            optim=config.optim,
            loop=config.loop,
            run_dir=run_dir,
            kind=PRETRAIN_KIND,
            config=config_to_dict(config),
            data_state=batches.state,
            ctx=ctx,
            resume=resume,
            max_steps=max_steps,
            progress=progress,
        )
        encoder_path = None
        if ctx.is_main:
            encoder_path = export_encoder(run_dir)
    return PretrainSummary(
        run_dir=run_dir,
        start_step=loop_summary.start_step,
        step=loop_summary.step,
        total_steps=loop_summary.total_steps,
        last_metrics=loop_summary.last_metrics,
        samples_per_s=loop_summary.samples_per_s,
        weights_sha256=loop_summary.weights_sha256,
        config_path=config_path,
        checkpoint_path=loop_summary.checkpoint_path,
        metrics_path=loop_summary.metrics_path,
        plot_path=loop_summary.plot_path,
        encoder_path=encoder_path,
    )


def _step_fn(batches: PretrainBatches, ctx: DistContext):
    def step(model: torch.nn.Module, index: int, generator: torch.Generator) -> StepResult:
        batch = batches.batch(index, ctx.rank, ctx.world_size).to(ctx.device)
        out = model(batch.points, batch.queries, batch.labels, generator=generator)
        with torch.no_grad():
            valid = batch.labels >= 0
            accuracy = ((out.logits > 0) == (batch.labels == 1))[valid].float().mean()
        return StepResult(
            loss=out.loss,
            metrics={
                "recon_loss": float(out.recon_loss),
                "contrastive_loss": float(out.contrastive_loss),
                "accuracy": float(accuracy),
            },
        )

    return step


def load_network(
    checkpoint_path: str | Path, device: str = "cpu"
) -> tuple[ReconstructionNetwork, PretrainConfig, int]:
    """(network in eval mode, its run config, steps trained) from a run's ``checkpoint.pt``."""
    checkpoint = load_checkpoint(checkpoint_path, kind=PRETRAIN_KIND, map_location=device)
    config = config_from_dict(PretrainConfig, checkpoint.config)
    network = ReconstructionNetwork(config.model)
    network.load_state_dict(checkpoint.state_dict)
    return network.to(device).eval(), config, checkpoint.step


def export_encoder(run_dir: str | Path) -> Path:
    """Write ``run_dir/encoder.pt`` (``ReconstructionEncoder``: weights + model config) from the latest checkpoint."""
    run_dir = Path(run_dir)
    network, _, step = load_network(run_dir / CHECKPOINT_NAME)
    path = run_dir / ENCODER_NAME
    network.encoder.save(path)
    logger.info("exported the encoder of step %d to %s", step, path)
    return path
