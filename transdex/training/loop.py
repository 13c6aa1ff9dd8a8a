"""The generic training loop of TransDex (pre-training now, the policy later).

One step = ``step_fn(model, step, generator) -> StepResult`` (the caller fetches its batch for that
step and computes the loss), then backward, gradient clipping, an AdamW update with a cosine
schedule after a linear warmup. Everything random in a step comes from ``step_generator(seed, step,
rank)`` and the data of a step is a pure function of the step (``sampler.batch_positions``),
so a resumed run replays exactly the steps it would have taken: same batches, same masks, same
losses, bit for bit on CPU.

Only rank 0 writes: ``metrics.jsonl`` (one JSON object per logged step), ``checkpoint.pt`` (atomic)
and ``curves.png`` (``training.metrics``). An evaluation hook (``evaluate(model, step)``) runs after the update
of each logged step and adds its scalars (a policy run's ``val_loss``) to that step's record. Under ``torchrun`` (WORLD_SIZE > 1) ``distributed`` joins the process group
(gloo on CPU, nccl on CUDA) and the model is wrapped in DistributedDataParallel; each rank takes its
own slice of the global batch.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn
from torch.nn.parallel import DistributedDataParallel

from formats.errors import ConfigError
from transdex.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from transdex.training.allocator import keep_freed_memory
from transdex.training.ema import EMA
from transdex.training.metrics import METRICS_NAME, PLOT_NAME, append_metrics, plot_metrics, truncate_metrics

logger = logging.getLogger(__name__)

CHECKPOINT_NAME = "checkpoint.pt"


@dataclass(frozen=True)
class OptimConfig:
    """AdamW + cosine schedule (authors: AdamW 5e-4, weight decay 0.05, cosine)."""

    lr: float = 5e-4
    weight_decay: float = 0.05  # applied to matrices only, not to biases, norms or tokens
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 100  # linear warmup from 0; short runs need it more than long ones
    min_lr_ratio: float = 0.01  # the cosine ends at lr x this
    grad_clip: float = 1.0  # max global gradient norm; 0 disables clipping

    def __post_init__(self) -> None:
        if self.lr <= 0:
            raise ConfigError("optim.lr", f"{self.lr}, expected > 0")
        if self.warmup_steps < 0:
            raise ConfigError("optim.warmup_steps", f"{self.warmup_steps}, expected >= 0")
        if not 0 <= self.min_lr_ratio <= 1:
            raise ConfigError("optim.min_lr_ratio", f"{self.min_lr_ratio}, expected in [0, 1]")
        if self.grad_clip < 0:
            raise ConfigError("optim.grad_clip", f"{self.grad_clip}, expected >= 0")


@dataclass(frozen=True)
class LoopConfig:
    """Length of the run and how often it reports."""

    total_steps: int = 2000  # the schedule's length; --max-steps may stop earlier, --resume goes on
    batch_size: int = 16  # samples per process and step
    log_every: int = 10
    checkpoint_every: int = 200
    seed: int = 0  # data order, masks, queries and initial weights all derive from it

    def __post_init__(self) -> None:
        for name in ("total_steps", "batch_size", "log_every", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"loop.{name}", f"{getattr(self, name)}, expected >= 1")


@dataclass(frozen=True)
class StepResult:
    """The loss to minimise and the scalars to log for one step."""

    loss: torch.Tensor
    metrics: dict[str, float]


StepFn = Callable[[nn.Module, int, torch.Generator], StepResult]
EvalFn = Callable[
    [nn.Module, int], dict[str, float]
]  # (the weights of the step, steps done) -> scalars to log
ProgressFn = Callable[[int, int, dict[str, float]], None]


@dataclass(frozen=True)
class DistContext:
    """This process's place in the run: rank, number of processes, its device."""

    rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


@contextlib.contextmanager
def distributed(device: str) -> Iterator[DistContext]:
    """Join the torchrun process group when WORLD_SIZE > 1 (gloo on CPU, nccl on CUDA), else run alone."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        yield DistContext(rank=0, world_size=1, device=torch.device(device))
        return
    is_cuda = torch.device(device).type == "cuda"
    torch_device = (
        torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}") if is_cuda else torch.device(device)
    )
    joined = not dist.is_initialized()
    if joined:
        dist.init_process_group(backend="nccl" if is_cuda else "gloo")
    try:
        yield DistContext(rank=dist.get_rank(), world_size=dist.get_world_size(), device=torch_device)
    finally:
        if joined:
            dist.destroy_process_group()


def step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    """The CPU torch.Generator of one step on one rank: a pure function of (seed, step, rank)."""
    state = np.random.SeedSequence([seed, step, rank]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def cosine_lr(step: int, total_steps: int, optim: OptimConfig) -> float:
    """Learning rate of 0-based ``step``: linear warmup, then cosine from lr down to lr x min_lr_ratio."""
    if step < optim.warmup_steps:
        return optim.lr * (step + 1) / optim.warmup_steps
    span = max(1, total_steps - optim.warmup_steps)
    progress = min(1.0, (step - optim.warmup_steps) / span)
    low = optim.lr * optim.min_lr_ratio
    return low + 0.5 * (optim.lr - low) * (1 + math.cos(math.pi * progress))


def make_optimizer(model: nn.Module, optim: OptimConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on weight matrices only (biases, norms, tokens: none)."""
    params = [p for p in model.parameters() if p.requires_grad]
    return torch.optim.AdamW(
        [
            {"params": [p for p in params if p.ndim >= 2], "weight_decay": optim.weight_decay},
            {"params": [p for p in params if p.ndim < 2], "weight_decay": 0.0},
        ],
        lr=optim.lr,
        betas=optim.betas,
    )


def weights_digest(model: nn.Module) -> str:
    """SHA-256 of every state_dict tensor's bytes in key order: equal digests, equal weights."""
    digest = hashlib.sha256()
    for key, value in sorted(model.state_dict().items()):
        digest.update(key.encode())
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


@dataclass(frozen=True)
class LoopSummary:
    """Where the run stands after ``train_loop``."""

    start_step: int  # steps already done when this call began (resume)
    step: int  # steps done now
    total_steps: int
    last_metrics: dict[str, float]
    samples_per_s: float  # all ranks together, over this call's steps
    weights_sha256: str  # of this rank's weights; equal on every rank under DDP
    checkpoint_path: Path
    metrics_path: Path
    plot_path: Path


def train_loop(
    model: nn.Module,
    step_fn: StepFn,
    *,
    optim: OptimConfig,
    loop: LoopConfig,
    run_dir: Path,
    kind: str,
    config: dict[str, Any],
    data_state: Callable[[int], dict[str, Any]],
    ctx: DistContext,
    resume: bool = False,
    max_steps: int | None = None,
    progress: ProgressFn | None = None,
    ema: EMA | None = None,
    evaluate: EvalFn | None = None,
) -> LoopSummary:
    """Train ``model`` from step 0 (or from ``run_dir/checkpoint.pt`` with ``resume``) to ``max_steps``.

    ``max_steps`` (default ``loop.total_steps``) only stops the run early: the schedule always spans
    ``loop.total_steps``, so stopping at 3 and resuming to 6 equals one run to 6. ``data_state(step)``
    is recorded in each checkpoint (the data order is recomputed from it, never stored batch by batch).
    ``ema`` is updated after every optimiser step and kept in the checkpoint. ``evaluate`` scores the weights of
    each logged step after its update (the EMA's when there is one, as exported) and on every rank.
    """
    keep_freed_memory()  # each step re-allocates the last one's activations: reuse them (training/allocator.py)
    run_dir = Path(run_dir)
    checkpoint_path, metrics_path, plot_path = (
        run_dir / CHECKPOINT_NAME,
        run_dir / METRICS_NAME,
        run_dir / PLOT_NAME,
    )
    stop = loop.total_steps if max_steps is None else min(max_steps, loop.total_steps)
    model.to(ctx.device)
    optimizer = make_optimizer(model, optim)
    start = 0
    if resume:
        checkpoint = load_checkpoint(checkpoint_path, kind=kind, map_location=ctx.device)
        if checkpoint.config != config:
            raise ConfigError(
                "config",
                f"differs from the one in {checkpoint_path.name}, expected the same config to resume",
            )
        model.load_state_dict(checkpoint.state_dict)
        optimizer.load_state_dict(checkpoint.optimizer)
        if ema is not None:
            ema.averaged.load_state_dict(checkpoint.ema_state_dict)
        start = checkpoint.step
        if ctx.is_main:
            truncate_metrics(metrics_path, start)
        logger.info("resumed %s at step %d", checkpoint_path, start)
    elif ctx.is_main and metrics_path.exists():
        metrics_path.unlink()
    trained = (
        DistributedDataParallel(model, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None)
        if ctx.world_size > 1
        else model
    )
    trained.train()
    last: dict[str, float] = {}
    began, window_start, window_steps = time.perf_counter(), time.perf_counter(), 0
    for step in range(start, stop):
        lr = cosine_lr(step, loop.total_steps, optim)
        for group in optimizer.param_groups:
            group["lr"] = lr
        result = step_fn(trained, step, step_generator(loop.seed, step, ctx.rank))
        optimizer.zero_grad(set_to_none=True)
        result.loss.backward()
        clip = optim.grad_clip if optim.grad_clip > 0 else float("inf")
        grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), clip))
        optimizer.step()
        done, window_steps = step + 1, window_steps + 1
        if ema is not None:
            ema.update(model, done)
        if done % loop.log_every == 0 or done == stop:
            evaluated = {} if evaluate is None else evaluate(model if ema is None else ema.averaged, done)
            now = time.perf_counter()
            last = _mean_over_ranks(
                {"loss": float(result.loss.detach()), **result.metrics, **evaluated, "grad_norm": grad_norm},
                ctx,
            )
            last = {
                "step": done,
                "lr": lr,
                **last,
                "samples_per_s": window_steps
                * loop.batch_size
                * ctx.world_size
                / max(now - window_start, 1e-9),
            }
            window_start, window_steps = now, 0
            if ctx.is_main:
                append_metrics(metrics_path, last)
        if ctx.is_main and (done % loop.checkpoint_every == 0 or done == stop):
            save_checkpoint(
                checkpoint_path,
                Checkpoint(
                    kind=kind,
                    config=config,
                    state_dict=model.state_dict(),
                    step=done,
                    optimizer=optimizer.state_dict(),
                    scheduler={"name": "cosine_warmup", "step": done},
                    rng={"seed": loop.seed, "scheme": "step_generator(seed, step, rank)"},
                    data=data_state(done),
                    ema_state_dict={} if ema is None else ema.averaged.state_dict(),
                ),
            )
            plot_metrics(metrics_path, plot_path)
        if progress is not None:
            progress(done, stop, last)
    elapsed = time.perf_counter() - began
    if ctx.world_size > 1:
        dist.barrier()
    steps_run = max(stop - start, 0)
    logger.info("trained steps %d..%d in %.1f s", start, stop, elapsed)
    return LoopSummary(
        start_step=start,
        step=max(stop, start),
        total_steps=loop.total_steps,
        last_metrics=last,
        samples_per_s=steps_run * loop.batch_size * ctx.world_size / max(elapsed, 1e-9),
        weights_sha256=weights_digest(model),
        checkpoint_path=checkpoint_path,
        metrics_path=metrics_path,
        plot_path=plot_path,
    )


def _mean_over_ranks(values: dict[str, float], ctx: DistContext) -> dict[str, float]:
    if ctx.world_size == 1:
        return values
    keys = sorted(values)
    tensor = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(tensor)
    return {k: float(v) / ctx.world_size for k, v in zip(keys, tensor.tolist())}
