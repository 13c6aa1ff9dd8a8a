"""Pre-training throughput of both presets against this machine's fp32 matmul FLOP rate.

Examples:
    .venv/bin/python benchmarks/pretrain.py
    .venv/bin/python benchmarks/pretrain.py --json

For each preset (``cpu``, ``paper``) a few full training steps (forward, backward, AdamW) run on
synthetic unit-sphere batches with the preset's query counts; the mask ratio is fixed at the middle
of the training range so every step costs the same. FLOPs per sample are counted by
``torch.utils.flop_counter.FlopCounterMode`` over one step (matmuls and attention, forward and
backward), with glibc's malloc keeping freed memory as ``train_loop`` sets it (``transdex.training.allocator``).
``flop_ratio`` = achieved FLOP/s / fp32 matmul FLOP/s measured in the same run (the baseline: the best this
machine does on large square matmuls); the presets' steps and the bound are timed in turn, round after round. The note in the task: a naive
PyTorch version of the paper preset trains about 1.2 samples/s on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable

import torch
from flops import interleaved_costs, report

from transdex.models.reconstruction import ReconstructionNetwork
from transdex.training.allocator import keep_freed_memory
from transdex.training.loop import make_optimizer
from transdex.training.pretrain import PretrainConfig, cpu, paper


def _batch(config: PretrainConfig, batch: int, generator: torch.Generator):
    points = torch.nn.functional.normalize(
        torch.randn(batch, config.model.num_points, 3, generator=generator), dim=-1
    )
    q = config.data.queries.num_queries
    queries = torch.rand(batch, q, 3, generator=generator) * 2.2 - 1.1
    labels = (torch.rand(batch, q, generator=generator) < 0.15).long()
    return points, queries, labels


def setup(name: str, config: PretrainConfig, batch: int) -> tuple[Callable[[int], None], dict[str, float]]:
    """One training step of the preset on a synthetic batch, and its row's fixed columns."""
    low, high = config.model.mask_ratio_range
    model_config = dataclasses.replace(config.model, mask_ratio=(low + high) / 2)
    network = ReconstructionNetwork(model_config, generator=torch.Generator().manual_seed(0)).train()
    optimizer = make_optimizer(network, config.optim)
    points, queries, labels = _batch(config, batch, torch.Generator().manual_seed(1))

    def step(i: int) -> None:
        out = network(points, queries, labels, generator=torch.Generator().manual_seed(i))
        optimizer.zero_grad(set_to_none=True)
        out.loss.backward()
        optimizer.step()

    params = sum(p.numel() for p in network.parameters() if p.requires_grad)
    row = {
        "preset": name,
        "batch": batch,
        "queries": config.data.queries.num_queries,
        "params_m": params / 1e6,
    }
    return step, row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument(
        "--steps", type=int, default=3, help="timed rounds, a step of each preset per round (median)"
    )
    args = parser.parse_args()
    keep_freed_memory()
    steps, rows = zip(setup("cpu", cpu(), batch=16), setup("paper", paper(), batch=2))
    flops, seconds, peak = interleaved_costs(list(steps), args.steps)
    for row, f, s in zip(rows, flops, seconds):
        row.update(samples_per_s=row["batch"] / s, gflop_per_sample=f / row["batch"] / 1e9)
    columns = [
        ("preset", "<7"),
        ("batch", ">5"),
        ("queries", ">7"),
        ("params_m", ".2f"),
        ("samples_per_s", ".2f"),
    ]
    report(list(rows), peak, [*columns, ("gflop_per_sample", ".2f")], args.json, rows_key="presets")


if __name__ == "__main__":
    main()
