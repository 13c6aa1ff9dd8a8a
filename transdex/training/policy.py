"""Training of a registered policy (TransDex, its ablations, the baselines) on a converted dataset.

Examples (through the CLI, which calls these functions):
    transdex train policy --dataset out/samples.zarr --policy transdex --pretrained runs/pre/encoder.pt --out runs/pour
    transdex train policy --dataset out/samples.zarr --policy dp3 --out runs/dp3 --preset paper --max-steps 200
    transdex train policy --dataset out/samples.zarr --out runs/dp3 --resume

A run folder holds ``config.json`` (the full ``PolicyTrainConfig``), ``metrics.jsonl`` (training losses, and
``val_loss`` on held-out episodes at every logged step), ``curves.png``, ``checkpoint.pt`` (latest, atomic:
weights, AdamW, schedule, data order; what ``--resume`` reads) and ``policy.pt`` (the policy alone, kind
``policy``: what ``transdex.inference.Policy.from_checkpoint`` and ``evaluate_policy_offline`` read).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError
from transdex.checkpoint import Checkpoint, save_checkpoint
from transdex.config import apply_overrides, config_to_dict, run_config, save_config
from transdex.inference import POLICY_KIND
from transdex.models.reconstruction import ReconstructionEncoder
from transdex.models.registry import build_policy, policy_config
from transdex.training.ema import EMA, EMAConfig
from transdex.training.feature_cache import cache_frozen_features
from transdex.training.loop import (
    DistContext,
    LoopConfig,
    OptimConfig,
    ProgressFn,
    StepResult,
    distributed,
    train_loop,
)
from transdex.training.policy_dataset import (
    Load,
    PolicyWindows,
    WindowSpec,
    dataset_stats,
    observation_keys,
    open_arrays,
)
from transdex.training.sampler import batch_positions, rows_at, train_val_split

logger = logging.getLogger(__name__)

POLICY_RUN_KIND = "policy_run"
POLICY_NAME = "policy.pt"
VAL_SEED = 12345  # the diffusion noise and steps of the validation loss: the same at every logged step


@dataclass(frozen=True)
class PolicyDataConfig:
    """Which episodes train and which validate, and how the arrays are read."""

    val_ratio: float = 0.1  # our choice: with tens of demonstrations this holds out at least one episode
    split_seed: int = 0  # separate from loop.seed, so runs with other seeds validate on the same episodes
    max_val_samples: int = 256  # held-out windows scored at each logged step (evenly spaced, fixed)
    load: Load = "auto"  # "memory", "lazy" (zarr reads per batch) or "auto" (memory when under 4 GiB)

    def __post_init__(self) -> None:
        if not 0 <= self.val_ratio < 1:
            raise ConfigError("data.val_ratio", f"{self.val_ratio}, expected in [0, 1)")
        if self.max_val_samples < 1:
            raise ConfigError("data.max_val_samples", f"{self.max_val_samples}, expected >= 1")


@dataclass(frozen=True)
class PolicyTrainConfig:
    """Everything a policy run depends on, saved as ``config.json`` and inside checkpoints."""

    policy: str = "transdex"  # a name of transdex.models.registry.POLICIES
    preset: str = "paper"  # the policy's network preset: paper, fast (TransDex variants), cpu, tiny
    model_overrides: tuple[str, ...] = ()  # "field=value" applied to the preset's network config
    pretrained_encoder: str | None = (
        None  # encoder.pt of a pre-training run; required by variants that use one
    )
    # The weights' moving average that validation and policy.pt use (diffusion_policy, DP3); None: the raw weights.
    ema: EMAConfig | None = field(default_factory=EMAConfig)
    data: PolicyDataConfig = field(default_factory=PolicyDataConfig)
    optim: OptimConfig = field(
        default_factory=lambda: OptimConfig(lr=8e-4, weight_decay=1e-6, warmup_steps=500)
    )
    loop: LoopConfig = field(
        default_factory=lambda: LoopConfig(
            total_steps=50_000, batch_size=32, log_every=50, checkpoint_every=1000
        )
    )

    def __post_init__(self) -> None:
        uses_encoder = getattr(self.model_config(), "pretrained_encoder", False)
        if uses_encoder and self.pretrained_encoder is None:
            raise ConfigError(
                "pretrained_encoder",
                f"missing for {self.policy}, which uses the pre-trained encoder, "
                "expected the encoder.pt of a pre-training run (or the policy transdex_no_pretrain)",
            )
        if not uses_encoder and self.pretrained_encoder is not None:
            raise ConfigError(
                "pretrained_encoder",
                f"given for {self.policy}, which has no pre-trained encoder, expected none",
            )

    def model_config(self) -> Any:
        """The network config: the preset with ``model_overrides`` applied."""
        return apply_overrides(policy_config(self.policy, self.preset), self.model_overrides)

    def network_config(self) -> Any:
        """``model_config`` with the pre-trained encoder's architecture read from its ``encoder.pt``: an encoder
        from any pre-training preset fits any policy preset."""
        config = self.model_config()
        if self.pretrained_encoder is None:
            return config
        return replace(config, encoder=ReconstructionEncoder.read_config(self.pretrained_encoder))


def policy_train_config(
    policy: str, preset: str = "paper", pretrained_encoder: str | Path | None = None
) -> PolicyTrainConfig:
    """The run preset: the authors' AdamW 8e-4 and batch 32 for ``paper`` and ``fast``, 2000 of those steps for
    ``cpu`` (about 50 minutes on one core, docs/training.md); a few steps of 4 for ``tiny``."""
    encoder = None if pretrained_encoder is None else str(pretrained_encoder)
    if preset == "tiny":
        return PolicyTrainConfig(
            policy=policy,
            preset=preset,
            pretrained_encoder=encoder,
            data=PolicyDataConfig(max_val_samples=8),
            optim=OptimConfig(lr=1e-3, weight_decay=1e-6, warmup_steps=2),
            loop=LoopConfig(total_steps=20, batch_size=4, log_every=5, checkpoint_every=50),
        )
    if preset == "cpu":
        return PolicyTrainConfig(
            policy=policy,
            preset=preset,
            pretrained_encoder=encoder,
            optim=OptimConfig(lr=8e-4, weight_decay=1e-6, warmup_steps=100),
            loop=LoopConfig(total_steps=2000, batch_size=32, log_every=100, checkpoint_every=250),
        )
    if preset == "fast":
        return PolicyTrainConfig(
            policy=policy,
            preset=preset,
            pretrained_encoder=encoder,
            optim=OptimConfig(lr=8e-4, weight_decay=1e-6, warmup_steps=200),
            loop=LoopConfig(total_steps=5000, batch_size=32, log_every=20, checkpoint_every=500),
        )
    return PolicyTrainConfig(policy=policy, preset=preset, pretrained_encoder=encoder)


@dataclass(frozen=True)
class PolicyTrainSummary:
    """What a call of ``train_policy`` did; ``to_dict`` is the CLI's ``--json`` object."""

    run_dir: Path
    policy: str
    start_step: int
    step: int
    total_steps: int
    last_metrics: dict[str, float]
    samples_per_s: float
    steps_per_s: float
    num_train_samples: int
    num_val_samples: int
    train_episodes: list[int]
    val_episodes: list[int]
    weights_sha256: str
    config_path: Path
    checkpoint_path: Path
    policy_path: Path
    metrics_path: Path
    plot_path: Path

    def to_dict(self) -> dict[str, Any]:
        return {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}


def train_policy(
    config: PolicyTrainConfig | None,
    dataset_path: str | Path,
    run_dir: str | Path,
    *,
    max_steps: int | None = None,
    resume: bool = False,
    progress: ProgressFn | None = None,
    device: str = "cpu",
) -> PolicyTrainSummary:
    """Train (or resume) policy ``config.policy`` in ``run_dir`` on ``dataset_path``; write ``policy.pt`` at the end.

    ``config`` None on resume reuses ``run_dir/config.json``. ``max_steps`` stops early without changing the
    schedule. The batch of step t is a pure function of (loop.seed, t, rank), so 3 steps + resume 3 equal 6.
    Under torchrun each process calls this same function (rank 0 writes the files).
    """
    run_dir = Path(run_dir)
    config, config_path = run_config(PolicyTrainConfig, config, run_dir, resume)
    model_config = config.network_config()
    reader = DatasetReader.open(dataset_path)
    val_mask = train_val_split(reader.num_episodes, config.data.val_ratio, config.data.split_seed)
    spec = WindowSpec.for_policy(model_config)
    arrays = open_arrays(reader, observation_keys(model_config), config.data.load)
    with distributed(device) as ctx:
        model = build_policy(config.policy, model_config, torch.Generator().manual_seed(config.loop.seed))
        model.set_normalizer(dataset_stats(reader, arrays))
        if config.pretrained_encoder is not None:  # also on resume: the frozen features are computed from it
            model.load_pretrained_encoder(config.pretrained_encoder)
        arrays = cache_frozen_features(model.to(ctx.device), arrays, config.loop.batch_size, ctx.device)
        train = PolicyWindows.build(reader, arrays, spec, ~val_mask, model_config.arm_dim)
        val = PolicyWindows.build(reader, arrays, spec, val_mask, model_config.arm_dim)
        if len(train) == 0:
            raise ConfigError(
                "dataset", f"{reader.path.name} gives no training windows, expected episodes of >= 1 frame"
            )
        val_samples = val.evenly_spaced(config.data.max_val_samples)
        if ctx.is_main:
            run_dir.mkdir(parents=True, exist_ok=True)
            if not resume:
                save_config(config, config_path)
        ema = None if config.ema is None else EMA(model, config.ema)
        logger.info(
            "training %s (%.2fM trainable parameters) on %d windows of %d episodes, %d held out; rank %d/%d",
            config.policy,
            sum(p.numel() for p in model.parameters() if p.requires_grad) / 1e6,
            len(train),
            int((~val_mask).sum()),
            int(val_mask.sum()),
            ctx.rank,
            ctx.world_size,
        )
        summary = train_loop(
            model,
            _step_fn(config, train, ctx),
            optim=config.optim,
            loop=config.loop,
            run_dir=run_dir,
            kind=POLICY_RUN_KIND,
            config=config_to_dict(config),
            data_state=lambda done: {
                "seed": config.loop.seed,
                "position": done * config.loop.batch_size * ctx.world_size,
                "split_seed": config.data.split_seed,
            },
            ctx=ctx,
            resume=resume,
            max_steps=max_steps,
            progress=progress,
            ema=ema,
            evaluate=_evaluate_fn(val, val_samples, config.loop.batch_size, ctx.device),
        )
        policy_path = run_dir / POLICY_NAME
        if ctx.is_main:
            save_run_policy(
                policy_path, config, model if ema is None else ema.averaged, summary.step, reader, val_mask
            )
    train_episodes, val_episodes = np.flatnonzero(~val_mask).tolist(), np.flatnonzero(val_mask).tolist()
    steps_run = summary.step - summary.start_step
    return PolicyTrainSummary(
        run_dir=run_dir,
        policy=config.policy,
        start_step=summary.start_step,
        step=summary.step,
        total_steps=summary.total_steps,
        last_metrics=summary.last_metrics,
        samples_per_s=summary.samples_per_s,
        steps_per_s=summary.samples_per_s / (config.loop.batch_size * ctx.world_size) if steps_run else 0.0,
        num_train_samples=len(train),
        num_val_samples=len(val),
        train_episodes=train_episodes,
        val_episodes=val_episodes,
        weights_sha256=summary.weights_sha256,
        config_path=config_path,
        checkpoint_path=summary.checkpoint_path,
        policy_path=policy_path,
        metrics_path=summary.metrics_path,
        plot_path=summary.plot_path,
    )


def _device_generator(generator: torch.Generator, device: torch.device) -> torch.Generator:
    """The step's generator on the model's device (CUDA sampling needs a CUDA generator), seeded from it."""
    if device.type == "cpu":
        return generator
    seed = int(torch.randint(0, 2**62, (1,), generator=generator))
    return torch.Generator(device).manual_seed(seed)


def _step_fn(config: PolicyTrainConfig, train: PolicyWindows, ctx: DistContext):
    """The loop's step: this rank's batch of the step, its training loss."""
    train_samples = np.arange(len(train), dtype=np.int64)
    batch_size = config.loop.batch_size

    def step(model: torch.nn.Module, index: int, generator: torch.Generator) -> StepResult:
        positions = batch_positions(index, batch_size, ctx.rank, ctx.world_size)
        batch = {
            key: value.to(ctx.device)
            for key, value in train.batch(rows_at(positions, train_samples, config.loop.seed)).items()
        }
        out = model(
            batch, _device_generator(generator, ctx.device)
        )  # forward is compute_loss (and DDP's hook)
        return StepResult(
            loss=out.loss,
            metrics={"arm_loss": float(out.arm_loss.detach()), "hand_loss": float(out.hand_loss.detach())},
        )

    return step


def _evaluate_fn(val: PolicyWindows, val_samples: np.ndarray, batch_size: int, device: torch.device):
    """The loop's evaluation hook: ``val_loss`` of the weights of the logged step (every record has it when
    episodes are held out)."""

    def evaluate(model: torch.nn.Module, done: int) -> dict[str, float]:
        return (
            {"val_loss": validation_loss(model, val, val_samples, batch_size, device)}
            if len(val_samples)
            else {}
        )

    return evaluate


@torch.no_grad()
def validation_loss(
    model: torch.nn.Module, windows: PolicyWindows, samples: np.ndarray, batch_size: int, device: torch.device
) -> float:
    """Mean training loss over fixed held-out windows, with fixed diffusion noise (comparable across steps)."""
    was_training = model.training
    model.eval()
    generator = _device_generator(torch.Generator().manual_seed(VAL_SEED), device)
    total = 0.0
    for first in range(0, len(samples), batch_size):
        chunk = samples[first : first + batch_size]
        batch = {key: value.to(device) for key, value in windows.batch(chunk).items()}
        total += float(model.compute_loss(batch, generator).loss) * len(chunk)
    model.train(was_training)
    return total / len(samples)


def save_run_policy(
    path: Path,
    config: PolicyTrainConfig,
    model: torch.nn.Module,
    step: int,
    reader: DatasetReader,
    val_mask: np.ndarray,
) -> None:
    """``policy.pt``: what ``inference.save_policy`` writes, plus the run config and its episode split.

    The split names episodes by index and source session, so that an evaluation on ``val`` can check it
    reads the same dataset.
    """
    training = {
        "run": config_to_dict(config),
        "dataset": str(reader.path),
        "episode_sessions": [info.source_session for info in reader.episodes],
        "train_episodes": np.flatnonzero(~val_mask).tolist(),
        "val_episodes": np.flatnonzero(val_mask).tolist(),
    }
    save_checkpoint(
        path,
        Checkpoint(
            kind=POLICY_KIND,
            config={"name": config.policy, "policy": config_to_dict(model.config), "training": training},
            state_dict=model.state_dict(),
            step=step,
        ),
    )
    logger.info("wrote %s (step %d)", path, step)
