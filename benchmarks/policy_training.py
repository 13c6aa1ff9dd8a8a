"""Policy-training throughput of the `cpu` presets against this machine's fp32 matmul FLOP rate.

Examples:
    .venv/bin/python benchmarks/policy_training.py
    .venv/bin/python benchmarks/policy_training.py --policies transdex dp3 --steps 5 --json

For each policy a few full training steps (loss, backward, AdamW, EMA update: what ``transdex train policy``
runs per step) on one synthetic batch of the contract's shapes (1024-point clouds, batch 32). TransDex reads
its frozen pre-trained encoder's feature per frame, as the trainer does (``transdex.training.feature_cache``);
the ``transdex (no feature cache)`` row, the baseline measured in the same run, encodes the hand-object
cloud inside every step instead. The ``transdex (amax pooling)`` row, the point encoders' baseline, max-pools
the per-point features by ``amax`` as the code before did, where the model takes ``max(...).values`` (same outputs;
amax's backward re-forms a (B, N, C) equality mask). The ``tacdex3d_p (message per edge)`` row, the taxel graph's baseline, forms
each message as the code before did, max_j (h_j - h_i) over a (B, N, k, C) difference, where the model takes
max_j h_j - h_i (the same bits). The ``transdex (ReLU on every point)`` row applies the point encoders' last ReLU
before the max-pool, where the model applies it after (the same bits). The ``transdex (Mish over two layouts)`` row
leaves out ``ContiguousGradient``, so the UNet's Mish backward meets a gradient in another layout than its input.
Every row runs with glibc's malloc keeping freed memory, as ``train_loop`` sets it
(``transdex.training.allocator``); the ``transdex (glibc's default malloc)`` row, its baseline, runs in a child
process that leaves malloc as it is (large tensors freshly mapped and faulted in at every step). FLOPs per sample are counted by ``torch.utils.flop_counter.FlopCounterMode``
over one step; ``flop_ratio`` = achieved FLOP/s / fp32 matmul FLOP/s of large square matmuls, measured in
the same run (``benchmarks/flops.py``, the bound ``benchmarks/pretrain.py`` uses too). The rows' steps and the
bound are timed in turn, round after round (``--steps`` rounds), so a load that comes and goes moves them alike. Weights are random: the cost does not depend on them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
from collections.abc import Callable
from unittest import mock

import numpy as np
import torch
from flops import interleaved_costs, report

from formats.rig import TAXEL_COUNT
from transdex import keys
from transdex.models.blocks import PointCloudEncoder
from transdex.models.registry import build_policy, policy_config
from transdex.models.tacdex3d import EdgeLayer
from transdex.models.unet1d import ContiguousGradient
from transdex.sim.privileged import OBJECT_POSE_DIM, OBJECT_SHAPE_DIM
from transdex.training.allocator import keep_freed_memory
from transdex.training.ema import EMA
from transdex.training.loop import OptimConfig, make_optimizer

NUM_POINTS = 1024  # p and n of the contract
OBSERVATION_SHAPES = {
    keys.GLOBAL_CLOUD_ZARR: (NUM_POINTS, 6),
    keys.HAND_OBJECT_CLOUD: (NUM_POINTS, 3),
    keys.HAND_OBJECT_CLOUD_VISION: (NUM_POINTS, 3),
    keys.TACTILE_POINTS: (50, 3),
    keys.TACTILE_POINT_FORCES: (50, 3),
    keys.FORCE_IMAGE: (22, 30, 3),
    keys.TACTILE_FORCES: (TAXEL_COUNT, 3),
    keys.TAXEL_POSITIONS: (TAXEL_COUNT, 3),
    keys.STATE: (22,),
    keys.OBJECT_POSE: (OBJECT_POSE_DIM,),
    keys.OBJECT_SHAPE: (OBJECT_SHAPE_DIM,),
}


def synthetic_batch(model: torch.nn.Module, batch: int, cached: bool) -> dict[str, torch.Tensor]:
    """One batch of the policy's observation windows and action targets; frozen inputs as features if cached."""
    config = model.config
    generator = torch.Generator().manual_seed(1)
    out: dict[str, torch.Tensor] = {}
    for key in config.observation_keys:
        if key == keys.TACTILE_POINTS_MASK:
            out[key] = torch.rand(batch, config.obs_T, 50, generator=generator) < 0.3
        else:
            out[key] = 0.1 * torch.randn(batch, config.obs_T, *OBSERVATION_SHAPES[key], generator=generator)
    for key, width in ((keys.ARM_ACTION, 6), (keys.HAND_ACTION, 16), (keys.ACTION, 22)):
        out[key] = torch.randn(batch, config.horizon, width, generator=generator)
    if cached:
        for key, feature_key in model.frozen_features().items():
            frames = out.pop(key)
            features = model.encode_frozen(key, frames.flatten(0, 1))
            out[feature_key] = features.reshape(batch, config.obs_T, -1)
    return out


def message_per_edge(layer: EdgeLayer, h: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """The taxel graph's baseline, ``EdgeLayer.forward`` as it was: the neighbours by ``torch.gather`` and the
    (B, N, k, C) difference of the definition reduced by ``amax``."""
    B, N, C = h.shape
    index = neighbours.reshape(1, -1, 1).expand(-1, -1, C)
    gathered = torch.gather(h.reshape(1, B * N, C), 1, index).reshape(B, N, -1, C)
    message = (gathered - h[:, :, None]).amax(dim=2)
    return h + torch.relu(layer.mlp(torch.cat([h, message], dim=-1)))


def relu_per_point(
    reduce: Callable[[torch.Tensor], torch.Tensor],
) -> Callable[[PointCloudEncoder, torch.Tensor, torch.Tensor | None], torch.Tensor]:
    """The point encoders' baselines, ``PointCloudEncoder.forward`` as it was: the ReLU on every point before the
    max-pool (the model applies it to the pooled feature), the pool over points by ``reduce``."""

    def forward(
        encoder: PointCloudEncoder, points: torch.Tensor, mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        h = torch.relu(encoder.point_mlp(points))
        if mask is None:
            return encoder.projection(reduce(h))
        h = h.masked_fill(~mask[..., None], float("-inf"))
        return encoder.projection(
            torch.where(mask.any(dim=1, keepdim=True), reduce(h), torch.zeros_like(h[:, 0]))
        )

    return forward


def amax_pool(h: torch.Tensor) -> torch.Tensor:
    """The max over points by ``amax`` (the first baseline; its backward re-forms a (B, N, C) equality mask)."""
    return h.amax(dim=1)


def max_pool(h: torch.Tensor) -> torch.Tensor:
    """The max over points by ``max(...).values``, as the model takes it."""
    return h.max(dim=1).values


def setup(
    name: str, label: str, batch: int, cached: bool = True, patches: tuple = ()
) -> tuple[Callable[[int], None], dict[str, object]]:
    """One training step of the policy on a synthetic batch, with ``patches`` (mock patches of the code as it
    was) active while it runs, and its row's fixed columns."""
    model = build_policy(name, policy_config(name, "cpu"), torch.Generator().manual_seed(0))
    data = synthetic_batch(model, batch, cached)
    model.set_normalizer(
        {
            key: {"min": -np.ones(c), "max": np.ones(c), "mean": np.zeros(c), "std": np.ones(c)}
            for key, field in model.normalizer.fields.items()
            for c in [field.min.numel()]
        }
    )
    model.train()
    optimizer = make_optimizer(model, OptimConfig())
    ema = EMA(model)

    def step(i: int) -> None:
        with contextlib.ExitStack() as stack:
            for patch in patches:
                stack.enter_context(patch)
            loss = model.compute_loss(data, torch.Generator().manual_seed(i)).loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            ema.update(model, i)

    params = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return step, {"policy": label, "batch": batch, "params_m": params / 1e6}


def measure(
    rows: list[tuple[Callable[[int], None], dict[str, object]]], rounds: int
) -> tuple[list[dict], float]:
    """The rows' samples/s and GFLOP/sample, timed in turn (``flops.interleaved_costs``), and the bound."""
    flops, seconds, peak = interleaved_costs([step for step, _ in rows], rounds)
    return [
        {**row, "samples_per_s": row["batch"] / s, "gflop_per_sample": f / row["batch"] / 1e9}
        for (_, row), f, s in zip(rows, flops, seconds)
    ], peak


def system_malloc_row(name: str, args: argparse.Namespace) -> dict[str, object]:
    """``name``'s row measured in a child process with glibc's malloc as it is (the setting cannot be undone)."""
    command = [sys.executable, __file__, "--system-malloc", "--policies", name]
    command += ["--batch", str(args.batch), "--steps", str(args.steps)]
    if args.threads:
        command += ["--threads", str(args.threads)]
    (row,) = json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
    return {**row, "policy": f"{name} (glibc's default malloc)"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--policies", nargs="+", default=["transdex", "dp3", "vitac3d", "tacdex3d_p", "privileged"]
    )
    parser.add_argument("--batch", type=int, default=32, help="windows per step (the cpu presets' batch)")
    parser.add_argument(
        "--steps", type=int, default=8, help="timed rounds, a step of each row per round (median)"
    )
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument(
        "--system-malloc",
        action="store_true",
        help="leave malloc as it is, no baseline rows (the child's run)",
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.system_malloc:
        print(json.dumps(measure([setup(name, name, args.batch) for name in args.policies], args.steps)[0]))
        return
    keep_freed_memory()
    rows = [setup(name, name, args.batch) for name in args.policies]
    if "transdex" in args.policies:
        rows.append(setup("transdex", "transdex (no feature cache)", args.batch, cached=False))
        for label, patch in (
            ("amax pooling", mock.patch.object(PointCloudEncoder, "forward", relu_per_point(amax_pool))),
            (
                "ReLU on every point",
                mock.patch.object(PointCloudEncoder, "forward", relu_per_point(max_pool)),
            ),
            ("Mish over two layouts", mock.patch.object(ContiguousGradient, "apply", lambda x: x)),
        ):
            rows.append(setup("transdex", f"transdex ({label})", args.batch, patches=(patch,)))
    if "tacdex3d_p" in args.policies:
        patch = mock.patch.object(EdgeLayer, "forward", message_per_edge)
        rows.append(setup("tacdex3d_p", "tacdex3d_p (message per edge)", args.batch, patches=(patch,)))
    results, peak = measure(rows, args.steps)
    if "transdex" in args.policies:
        results.insert(len(args.policies), system_malloc_row("transdex", args))
    columns = [("policy", "<33"), ("batch", ">5"), ("params_m", ".2f"), ("samples_per_s", ".2f")]
    report(results, peak, [*columns, ("gflop_per_sample", ".3f")], args.json)


if __name__ == "__main__":
    main()
