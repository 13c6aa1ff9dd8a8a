"""Throughput of pre-training corpus generation: accepted grasps/s and samples/s, and where time goes.

Examples:
    .venv/bin/python benchmarks/gen_pretrain.py
    .venv/bin/python benchmarks/gen_pretrain.py --grasps 64 --workers 2 --json

Two rows, measured in the same run on the same machine:

- ``generate_corpus``: the library path (analytic synergy closing with a bounded distance sweep,
  settling that stops once the glass rests or drops, one pybullet client per worker reset per chunk
  and one glass body per grasp moved between attempts, cached glass URDFs and meshes, the hand
  sampled once into a pool and moved per grasp, vectorised noise), ``--workers`` processes,
  default config (n = m = 2048, V = 4), written to a temporary corpus.
- ``fist_squeeze``: the same with the settling targets driven on to the fist (``grasp.squeeze`` 1.0, the
  default before #23), which squeezes most glasses out of the hand: the acceptance lever, in the same run.
- ``baseline``: ``--baseline-attempts`` attempts in one process, a fresh pybullet connection per
  grasp, fingers closed by physics stepping (``close_by_stepping``: 240 steps with a contact query
  each), every settling step run (``max_settle_steps``), the hand's collision shapes meshed and
  sampled anew for every sample, no caches. Same approach, gravity and rejection rules.

Time split: physics (closing + settling, all attempts), sampling (hand and ground truth), noise
(the noisy object part), writing, as reported by the library. Rates are attempts/s x acceptance;
``x base`` is the ratio of accepted grasps per second to the baseline's, ``x/attempt`` that of
seconds per attempt (the two closings accept different shares). ``extrapolated_100k_min`` is
100,000 samples at the measured samples/s.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from formats.errors import ConfigError
from formats.rig import load_default_rig
from transdex.corpus.generate import CorpusConfig, child_rng, generate_corpus, grasp_object
from transdex.corpus.grasps import AttemptStats, ClearanceSpheres, GraspSimulator, HandModel, synthesize_grasp
from transdex.corpus.noise import apply_noise, draw_noise
from transdex.corpus.sampling import LinkSurfacePool, SurfaceMesh
from transdex.geometry.transforms import transform_points
from transdex.sim.glassware import glass_mesh, sample_glass


def run_library(grasps: int, workers: int, config: CorpusConfig, seed: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as folder:
        summary = generate_corpus(Path(folder) / "bench.zarr", config, grasps, seed=seed, workers=workers)
    return {
        "grasps": summary.accepted_grasps,
        "attempts": summary.attempts,
        "acceptance": summary.acceptance_rate,
        "samples": summary.samples_written,
        "seconds": summary.total_s,
        "physics_s": summary.physics_s,
        "sampling_s": summary.sampling_s,
        "noise_s": summary.noise_s,
        "writing_s": summary.writing_s,
        "rejected": summary.rejected,
    }


def run_baseline(attempts: int, config: CorpusConfig, seed: int) -> dict[str, float]:
    """``attempts`` baseline attempts over successive grasps; accepted ones are sampled and noised."""
    rig = load_default_rig()
    hand = HandModel.from_rig(rig)
    spheres = ClearanceSpheres.from_hand(hand, rig)
    links = [hand.urdf.link(name) for name in hand.tree.link_names]
    stats = AttemptStats()
    timing = {"sampling_s": 0.0, "noise_s": 0.0}
    began = time.perf_counter()
    k = config.num_object_input_points
    grasp_config = replace(config.grasp, max_attempts=8)
    g = 0
    while stats.attempts < attempts:
        category, shape = grasp_object(config, seed, g)
        spec = sample_glass(config.categories[category], shape, seed)
        try:
            with GraspSimulator(
                hand, grasp_config
            ) as sim:  # reconnect and regenerate the glass URDF per grasp
                grasp = synthesize_grasp(sim, spheres, spec, seed, g, stats, stepping=True)
        except ConfigError:
            g += 1
            continue
        start = time.perf_counter()
        mesh = SurfaceMesh.from_trimesh(glass_mesh(spec))
        poses = hand.link_poses(grasp.q_hand[None])[0]
        transform_points(
            grasp.palm_from_object, mesh.sample(config.num_object_points, child_rng(seed, g, 2))[0]
        )
        for v in range(config.variants_per_grasp):
            rng = child_rng(seed, g, 3, v)
            pool = LinkSurfacePool.build(links, config.num_hand_points, rng)  # mesh and sample the hand again
            pool.sample(poses, config.num_hand_points, rng)
            points = transform_points(grasp.palm_from_object, mesh.sample(k, rng)[0])
            noise_start = time.perf_counter()
            apply_noise(points, draw_noise(config.noise, points.mean(axis=0), rng), config.noise, rng)
            timing["noise_s"] += time.perf_counter() - noise_start
        timing["sampling_s"] += time.perf_counter() - start
        g += 1
    timing["sampling_s"] -= timing["noise_s"]
    return {
        "grasps": stats.accepted,
        "attempts": stats.attempts,
        "acceptance": stats.accepted / stats.attempts,
        "samples": stats.accepted * config.variants_per_grasp,
        "seconds": time.perf_counter() - began,
        "physics_s": stats.physics_s,
        "writing_s": 0.0,
        **timing,
        "rejected": stats.rejected,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grasps", type=int, default=48, help="accepted grasps for the library row")
    parser.add_argument(
        "--baseline-attempts", type=int, default=40, help="grasp attempts for the baseline row"
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    config = CorpusConfig()
    rows = {
        "generate_corpus": run_library(args.grasps, args.workers, config, args.seed),
        "fist_squeeze": run_library(
            args.grasps, args.workers, replace(config, grasp=replace(config.grasp, squeeze=1.0)), args.seed
        ),
        "baseline": run_baseline(args.baseline_attempts, config, args.seed),
    }
    for row in rows.values():
        # Per attempt x acceptance: a few baseline attempts may accept no grasp at all.
        row["grasps_per_s"] = row["attempts"] * row["acceptance"] / row["seconds"]
        row["samples_per_s"] = row["grasps_per_s"] * config.variants_per_grasp
        row["seconds_per_attempt"] = row["seconds"] / row["attempts"]
        row["extrapolated_100k_min"] = (
            100_000 / row["samples_per_s"] / 60 if row["samples_per_s"] else float("inf")
        )
    # Ratios to the baseline: accepted grasps per second (the figure that matters), and seconds per
    # attempt (the work done per simulation, whatever the acceptance).
    for row in rows.values():
        row["speedup"] = row["grasps_per_s"] / rows["baseline"]["grasps_per_s"]
        row["attempt_speedup"] = rows["baseline"]["seconds_per_attempt"] / row["seconds_per_attempt"]
    if args.json:
        print(json.dumps({"workers": args.workers, "rows": rows}, default=float))
        return 0
    header = (
        f"{'row':<16}{'grasps/s':>10}{'samples/s':>11}{'accept':>8}{'physics':>9}{'sampling':>10}{'noise':>7}"
        f"{'writing':>9}{'total s':>9}{'100k min':>10}{'x base':>8}{'x/attempt':>10}"
    )
    print(header)
    for name, r in rows.items():
        print(
            f"{name:<16}{r['grasps_per_s']:>10.2f}{r['samples_per_s']:>11.1f}{r['acceptance']:>8.1%}"
            f"{r['physics_s']:>9.1f}{r['sampling_s']:>10.2f}{r['noise_s']:>7.2f}{r['writing_s']:>9.2f}"
            f"{r['seconds']:>9.1f}{r['extrapolated_100k_min']:>10.1f}{r['speedup']:>8.1f}{r['attempt_speedup']:>10.1f}"
        )
    print(
        f"(physics/sampling/noise/writing: seconds summed over {args.workers} workers for the library rows)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
