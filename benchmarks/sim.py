"""Simulated seconds per wall second of the simulated rig, per task.

Examples:
    .venv/bin/python benchmarks/sim.py
    .venv/bin/python benchmarks/sim.py --seconds 3 --json

For each task (seed 0) it measures, in the same run:
- baseline: the expert alone, physics and control at 240 / 100 Hz, no sensor (`evaluate_expert`);
- record: a full `transdex sim record` session with the default rig, two 640x480 cameras at 30 Hz
  (two renders each when glass is in view, D435 noise and transparent corruption), tactile at 30 Hz,
  glove, mocap, writing every file;
- record (samples): the shipped samples' settings, 424x240 cameras at 5 Hz with bz2 bags.
The ratio column is each figure over the baseline's: what recording costs on top of the physics.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from transdex.keys import TASKS
from transdex.sim.recorder import RecordConfig, evaluate_expert, record_session

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=None, help="sim seconds per run (default: the expert's)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory(prefix="transdex-bench-sim-") as work:
        for task in TASKS:
            started = time.perf_counter()
            evaluate_expert(task, 0, seconds=args.seconds)
            physics_wall = time.perf_counter() - started
            full = record_session(task, Path(work) / f"{task}-full", 0, RecordConfig(seconds=args.seconds))
            samples = record_session(
                task,
                Path(work) / f"{task}-samples",
                0,
                RecordConfig(seconds=args.seconds, camera_rate_hz=5.0, bag_compression="bz2"),
                ROOT / "samples" / "rig.yaml",
            )
            sim_s = full.sim_seconds
            baseline = sim_s / physics_wall
            rows[task] = {
                "sim_s": sim_s,
                "baseline_sim_s_per_wall_s": baseline,
                "record_sim_s_per_wall_s": sim_s / full.wall_seconds,
                "record_samples_sim_s_per_wall_s": samples.sim_seconds / samples.wall_seconds,
                "record_ratio_to_baseline": (sim_s / full.wall_seconds) / baseline,
                "record_samples_ratio_to_baseline": (samples.sim_seconds / samples.wall_seconds) / baseline,
            }
    if args.json:
        print(json.dumps(rows, sort_keys=True))
        return
    print(
        f"{'task':<8}{'sim s':>7}{'physics only':>14}{'record 640x480@30':>19}{'ratio':>7}{'record samples':>16}{'ratio':>7}"
    )
    for task, r in rows.items():
        print(
            f"{task:<8}{r['sim_s']:>7.1f}{r['baseline_sim_s_per_wall_s']:>14.2f}{r['record_sim_s_per_wall_s']:>19.2f}"
            f"{r['record_ratio_to_baseline']:>7.2f}{r['record_samples_sim_s_per_wall_s']:>16.2f}{r['record_samples_ratio_to_baseline']:>7.2f}"
        )
    print("figures in simulated seconds per wall second; ratio = over the physics-only baseline")


if __name__ == "__main__":
    main()
