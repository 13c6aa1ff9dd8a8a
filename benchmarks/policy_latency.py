"""Latency of one action chunk (batch 1) of the TransDex policy, paper and fast presets, against bounds.

Examples:
    .venv/bin/python benchmarks/policy_latency.py
    .venv/bin/python benchmarks/policy_latency.py --threads 1 --json

Rows per preset: ``cached`` is ``transdex.inference.Policy`` as a robot loop runs it (a new frame is encoded
once, fusion and heads run over the cached window); ``uncached`` is the baseline measured in the same run, the
straightforward version that re-encodes the whole obs_T window every chunk. Both give the same actions for the
same seed (checked here, ``same_outputs``). ``split`` times the parts of one cached chunk: encoders (one frame),
fusion, one denoising step. ``flop_bound_ms`` = model FLOPs of a cached chunk (torch.utils.flop_counter) /
fp32 matmul GFLOP/s measured in this run; ``weight_bound_ms`` = weight bytes a chunk must stream (the hand UNet
once per denoising step) / matrix-vector GB/s measured in this run: at batch 1 the UNet reads far more bytes
than it computes on. Weights are random: latency does not depend on them.

``compiled_ms`` is the same cached loop with ``transdex.inference.compile_model`` (``torch.compile``, compiled
before timing; ``compile_s`` its first chunk; only for ``--compiled-presets``, default fast), ``compiled_max_diff``
its largest action difference from eager.
``int8_ms`` is the same cached loop with ``transdex.models.quantize`` (``--precision int8``), ``int8_speedup``
the fp32 cached time over it, ``int8_max_diff`` the largest action difference from fp32 over the timed chunks
(random weights: how far a trained policy moves is ``transdex eval policy --precision int8``, docs/policies.md).
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from transdex import keys
from transdex.inference import Policy, compile_model
from transdex.models.quantize import quantize_int8
from transdex.models.registry import build_policy, policy_config
from transdex.models.transdex_policy import TransDexPolicy

NUM_POINTS = 1024  # p and n of the contract
COMPILED = ("compile_s", "compiled_ms", "compiled_speedup", "compiled_chunks_per_s", "compiled_max_diff")


def synthetic_frame(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One observation frame of the contract with plausible ranges (no time axis)."""
    mask = rng.random(50) < 0.3
    return {
        keys.GLOBAL_CLOUD_ZARR: np.concatenate(
            [rng.normal(0, 0.3, (NUM_POINTS, 3)), rng.random((NUM_POINTS, 3))], 1
        ),
        keys.HAND_OBJECT_CLOUD: rng.normal(0, 0.05, (NUM_POINTS, 3)),
        keys.TACTILE_POINTS: rng.normal(0, 0.05, (50, 3)) * mask[:, None],
        keys.TACTILE_POINTS_MASK: mask,
        keys.FORCE_IMAGE: rng.normal(0, 2, (22, 30, 3)),
        keys.STATE: rng.normal(0, 0.5, 22),
    }


def dataset_stats() -> dict[str, dict[str, np.ndarray]]:
    def box(low: float, high: float, c: int) -> dict[str, np.ndarray]:
        return {"min": np.full(c, low), "max": np.full(c, high), "mean": np.zeros(c), "std": np.ones(c)}

    return {keys.STATE: box(-1, 1, 22), keys.FORCE_IMAGE: box(-15, 25, 3), keys.ACTION: box(-1, 1, 22)}


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def matmul_gflops() -> float:
    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    return 2 * 1024**3 / median_ms(lambda: a @ b, 10) / 1e6


def matvec_gbs() -> float:
    w, v = torch.randn(4096, 8192), torch.randn(8192)  # 128 MB: larger than the caches
    return w.numel() * 4 / median_ms(lambda: torch.mv(w, v), 10) / 1e6


def run_chunks(policy: Policy, frames: list[dict[str, np.ndarray]]) -> tuple[float, list[np.ndarray]]:
    """Median ms per chunk over the frames after the window is full; the actions of every chunk."""
    policy.reset()
    times, actions = [], []
    for i, frame in enumerate(frames):
        start = time.perf_counter()
        chunk = policy.step(frame)
        if i >= policy.obs_T:
            times.append(time.perf_counter() - start)
        actions.append(chunk.action)
    return statistics.median(times) * 1e3, actions


def compiled_row(
    model: TransDexPolicy,
    frames: list[dict[str, np.ndarray]],
    cached_ms: float,
    cached_actions: list[np.ndarray],
) -> dict[str, float]:
    """The cached loop again through ``compile_model``, compiled before timing."""
    compiled = compile_model(copy.deepcopy(model))
    start = time.perf_counter()
    Policy(compiled, seed=1).step(frames[0])
    compile_s = time.perf_counter() - start
    compiled_ms, compiled_actions = run_chunks(Policy(compiled, seed=1, action_steps=1), frames)
    return {
        "compile_s": compile_s,
        "compiled_ms": compiled_ms,
        "compiled_speedup": cached_ms / compiled_ms,
        "compiled_chunks_per_s": 1e3 / compiled_ms,
        "compiled_max_diff": max(
            float(np.abs(a - b).max()) for a, b in zip(cached_actions, compiled_actions)
        ),
    }


def measure(preset: str, repeats: int, gflops: float, gbs: float, compiled: bool) -> dict[str, object]:
    model = build_policy("transdex", policy_config("transdex", preset), torch.Generator().manual_seed(0))
    assert isinstance(model, TransDexPolicy)
    model.set_normalizer(dataset_stats())
    model.eval()
    rng = np.random.default_rng(0)
    frames = [synthetic_frame(rng) for _ in range(model.config.obs_T + repeats)]
    cached_ms, cached_actions = run_chunks(Policy(model, seed=1, action_steps=1), frames)
    uncached_ms, uncached_actions = run_chunks(Policy(model, seed=1, action_steps=1, cache=False), frames)
    same = all(np.allclose(a, b, rtol=1e-5, atol=1e-5) for a, b in zip(cached_actions, uncached_actions))
    int8_ms, int8_actions = run_chunks(Policy(quantize_int8(model), seed=1, action_steps=1), frames)
    int8_diff = max(float(np.abs(a - b).max()) for a, b in zip(cached_actions, int8_actions))

    one = Policy(model).frame_tensors(frames[0])
    window = {key: value.expand(1, model.config.obs_T, *value.shape[2:]) for key, value in one.items()}
    with torch.inference_mode():
        features = model.encode_frames(window)
        _, hand_cond = model.conditions(features)
        unet = model.hand_head.unet
        condition = unet.condition(hand_cond)
        x = torch.zeros(1, model.config.pred_T, model.config.hand_dim)
        k = torch.tensor([model.config.scheduler.num_train_timesteps // 2])
        split = {
            "encoders_ms": median_ms(lambda: model.encode_frames(one), repeats),
            "fusion_ms": median_ms(lambda: model.conditions(features), repeats),
            "denoising_step_ms": median_ms(lambda: unet(x, k, condition), repeats),
        }
        with FlopCounterMode(display=False) as counter:
            model.encode_frames(one)  # the new frame ...
            model.predict_from_features(
                features, torch.Generator().manual_seed(0)
            )  # ... and the window's heads
        flops = counter.get_total_flops()
    steps = model.config.scheduler.num_inference_steps
    unet_bytes = sum(p.numel() for p in unet.parameters()) * 4
    other_bytes = sum(p.numel() for p in model.parameters()) * 4 - unet_bytes
    weight_bytes = unet_bytes * steps + other_bytes
    return {
        "preset": preset,
        "obs_T": model.config.obs_T,
        "pred_T": model.config.pred_T,
        "ddim_steps": steps,
        "parameters_m": sum(p.numel() for p in model.parameters()) / 1e6,
        "cached_ms": cached_ms,
        "uncached_ms": uncached_ms,
        "speedup": uncached_ms / cached_ms,
        "chunks_per_s": 1e3 / cached_ms,
        "same_outputs": same,
        **(compiled_row(model, frames, cached_ms, cached_actions) if compiled else dict.fromkeys(COMPILED)),
        "int8_ms": int8_ms,
        "int8_speedup": cached_ms / int8_ms,
        "int8_max_diff": int8_diff,
        **split,
        "gflop_per_chunk": flops / 1e9,
        "flop_bound_ms": flops / gflops / 1e6,
        "flop_bound_ratio": cached_ms / (flops / gflops / 1e6),
        "weight_mb_per_chunk": weight_bytes / 1e6,
        "weight_bound_ms": weight_bytes / gbs / 1e6,
        "weight_bound_ratio": cached_ms / (weight_bytes / gbs / 1e6),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["paper", "fast"])
    parser.add_argument("--repeats", type=int, default=5, help="chunks timed per row (median)")
    parser.add_argument(
        "--compiled-presets", nargs="*", default=["fast"], help="presets with compiled rows (paper: minutes)"
    )
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    gflops, gbs = matmul_gflops(), matvec_gbs()
    rows = [
        measure(preset, args.repeats, gflops, gbs, preset in args.compiled_presets) for preset in args.presets
    ]
    result = {"threads": torch.get_num_threads(), "matmul_gflops": gflops, "matvec_gbs": gbs, "rows": rows}
    if args.json:
        print(json.dumps(result))
        return
    print(f"threads {result['threads']}, fp32 matmul {gflops:.0f} GFLOP/s, matrix-vector {gbs:.1f} GB/s")
    columns = [
        "preset",
        "cached_ms",
        "uncached_ms",
        "speedup",
        "chunks_per_s",
        "encoders_ms",
        "fusion_ms",
        "denoising_step_ms",
        "gflop_per_chunk",
        "flop_bound_ratio",
        "weight_bound_ms",
        "weight_bound_ratio",
        "same_outputs",
        *COMPILED[1:],
        "int8_ms",
        "int8_speedup",
        "int8_max_diff",
    ]
    print(" | ".join(columns))
    for row in rows:
        print(" | ".join(f"{row[c]:.2f}" if isinstance(row[c], float) else str(row[c]) for c in columns))


if __name__ == "__main__":
    sys.exit(main())
