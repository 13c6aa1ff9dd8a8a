"""Pre-training throughput of both presets against this machine's fp32 matmul FLOP rate.

Examples:
    .venv/bin/python benchmarks/pretrain.py
    .venv/bin/python benchmarks/pretrain.py --json

For each preset (``cpu``, ``paper``) a few full training steps (forward, backward, AdamW) run on
synthetic unit-sphere batches with the preset's query counts; the mask ratio is fixed at the middle
of the training range so every step costs the same. FLOPs per sample are counted by
``torch.utils.flop_counter.FlopCounterMode`` over one step (matmuls and attention, forward and
backward). ``flop_ratio`` = achieved FLOP/s / fp32 matmul FLOP/s measured in the same run (the
baseline: the best this machine does on large square matmuls). The note in the task: a naive
PyTorch version of the paper preset trains about 1.2 samples/s on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from transdex.models.reconstruction import ReconstructionNetwork
from transdex.training.loop import make_optimizer
from transdex.training.pretrain import PretrainConfig, cpu, paper


def matmul_gflops(size: int = 1024, repeats: int = 10) -> float:
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * size**3 / statistics.median(times) / 1e9


def _batch(config: PretrainConfig, batch: int, generator: torch.Generator):
    points = torch.nn.functional.normalize(
        torch.randn(batch, config.model.num_points, 3, generator=generator), dim=-1
    )
    q = config.data.queries.num_queries
    queries = torch.rand(batch, q, 3, generator=generator) * 2.2 - 1.1
    labels = (torch.rand(batch, q, generator=generator) < 0.15).long()
    return points, queries, labels


def measure(name: str, config: PretrainConfig, batch: int, steps: int) -> dict[str, float]:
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

    counter = FlopCounterMode(display=False)
    with counter:
        step(0)
    times = []
    for i in range(steps):
        start = time.perf_counter()
        step(i + 1)
        times.append(time.perf_counter() - start)
    seconds = statistics.median(times)
    params = sum(p.numel() for p in network.parameters() if p.requires_grad)
    return {
        "preset": name,
        "batch": batch,
        "queries": config.data.queries.num_queries,
        "params_m": params / 1e6,
        "samples_per_s": batch / seconds,
        "gflop_per_sample": counter.get_total_flops() / batch / 1e9,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--steps", type=int, default=3, help="timed steps per preset (median)")
    args = parser.parse_args()
    peak = matmul_gflops()
    rows = [
        measure("cpu", cpu(), batch=16, steps=args.steps),
        measure("paper", paper(), batch=2, steps=args.steps),
    ]
    for row in rows:
        row["achieved_gflops"] = row["samples_per_s"] * row["gflop_per_sample"]
        row["flop_ratio"] = row["achieved_gflops"] / peak
    result = {"matmul_gflops": peak, "threads": torch.get_num_threads(), "presets": rows}
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
        return
    sys.stdout.write(f"fp32 matmul 1024^3: {peak:.1f} GFLOP/s on {result['threads']} threads\n")
    sys.stdout.write(
        f"{'preset':<7}{'batch':>6}{'queries':>8}{'params M':>9}{'samples/s':>10}{'GFLOP/sample':>13}"
        f"{'GFLOP/s':>9}{'ratio':>7}\n"
    )
    for r in rows:
        sys.stdout.write(
            f"{r['preset']:<7}{r['batch']:>6}{r['queries']:>8}{r['params_m']:>9.2f}{r['samples_per_s']:>10.2f}"
            f"{r['gflop_per_sample']:>13.2f}{r['achieved_gflops']:>9.1f}{r['flop_ratio']:>7.2f}\n"
        )


if __name__ == "__main__":
    main()
