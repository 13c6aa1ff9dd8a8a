"""The FLOP bound the training benchmarks compare against, and their shared table."""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import torch
from torch.utils.flop_counter import FlopCounterMode


def matmul_gflops(size: int = 1024, repeats: int = 10) -> float:
    """fp32 GFLOP/s of large square matmuls on this machine now: the best it does, the bound."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * size**3 / statistics.median(times) / 1e9


def interleaved_costs(
    steps: list[Callable[[int], None]], rounds: int
) -> tuple[list[float], list[float], float]:
    """(FLOPs of each ``step(0)``, counted by FlopCounterMode; the median seconds of its timed steps; the bound).

    The rows are timed in turn, round after round, and the matmul bound once per round (its median is returned,
    in GFLOP/s): a load that comes and goes during the run moves every row and the bound alike, where rows timed
    one after the other would each see a different machine.
    """
    flops = []
    for step in steps:
        counter = FlopCounterMode(display=False)
        with counter:
            step(0)
        step(1)  # untimed: the first plain step grows the heap and fills the kernels' caches
        flops.append(counter.get_total_flops())
    times: list[list[float]] = [[] for _ in steps]
    bounds = []
    for r in range(rounds):
        bounds.append(matmul_gflops(repeats=3))
        for step, row in zip(steps, times):
            start = time.perf_counter()
            step(r + 2)
            row.append(time.perf_counter() - start)
    return flops, [statistics.median(row) for row in times], statistics.median(bounds)


def report(
    rows: list[dict[str, Any]],
    peak: float,
    columns: list[tuple[str, str]],
    as_json: bool,
    rows_key: str = "rows",
) -> None:
    """Add ``achieved_gflops`` and ``flop_ratio`` to each row (samples/s x GFLOP/sample over ``peak``), then
    print one JSON object (the rows under ``rows_key``) or a table of ``columns`` ((key, format spec) pairs;
    the two added columns last)."""
    for row in rows:
        row["achieved_gflops"] = row["samples_per_s"] * row["gflop_per_sample"]
        row["flop_ratio"] = row["achieved_gflops"] / peak
    result = {"matmul_gflops": peak, "threads": torch.get_num_threads(), rows_key: rows}
    if as_json:
        sys.stdout.write(json.dumps(result) + "\n")
        return
    sys.stdout.write(f"fp32 matmul 1024^3: {peak:.1f} GFLOP/s on {result['threads']} threads\n")
    columns = [*columns, ("achieved_gflops", ".1f"), ("flop_ratio", ".2f")]
    sys.stdout.write(" | ".join(key for key, _ in columns) + "\n")
    for row in rows:
        sys.stdout.write(" | ".join(format(row[key], spec) for key, spec in columns) + "\n")
