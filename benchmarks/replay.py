"""Replay success: each task's demonstrations replayed through the closed loop, beside the expert's success.

Examples:
    .venv/bin/python benchmarks/replay.py                       # 20 seeds per task, 2 processes
    .venv/bin/python benchmarks/replay.py --tasks pour --seeds 5 --json

For each task and seed 0..N-1 it records the scripted expert's session (the tests' small-camera rig, cameras
at 10 Hz), converts it with the default conversion, and replays the dataset's own `action` rows through the
closed-loop evaluation in the scene of the same seed (`transdex.evaluation.replay`). The baseline is the expert
on the same seeds (the recording's own outcome); the ratio is the replay's successes on the seeds where the
expert succeeded over the expert's successes: a perfect imitator's share of the expert (goal: at least 0.95).

A third column measures how sensitive the task's physics is to a tiny perturbation of a perfect demonstration:
the expert itself, closed loop, with every command executed one control tick (10 ms) late. Where it loses seeds
the expert wins, a replay that differs from the recording by milliseconds can lose them too.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import multiprocessing
import sys
import tempfile
import time
from pathlib import Path

import yaml

from formats.dataset_zarr import DatasetReader
from formats.rig import default_rig_path, read_rig, scale_cameras
from transdex.evaluation.replay import replay_demonstration
from transdex.keys import TASKS
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.convert import convert_sessions
from transdex.sim.experts.base import Command, Expert
from transdex.sim.experts.registry import make_expert
from transdex.sim.recorder import RecordConfig, expert_rng, record_session
from transdex.sim.rollout import run
from transdex.sim.scene import RigScene

CAMERA_SCALE = 8  # 640x480 -> 80x60, as tests/factories.py: the replay does not depend on image size


class _OneTickLate:
    """The expert, each command executed one control tick after it was computed."""

    def __init__(self, expert: Expert):
        self.expert = expert
        self.previous: Command | None = None

    def command(self, t_s: float, scene: RigScene) -> Command:
        late, self.previous = self.previous, self.expert.command(t_s, scene)
        return late if late is not None else self.previous

    def observe(self, t_s: float, scene: RigScene) -> None:
        self.expert.observe(t_s, scene)


def _late_expert(task: str, seed: int, rig: Path) -> str:
    expert = make_expert(task)
    with RigScene(read_rig(rig), expert.scene_config) as scene:
        expert.setup(scene, expert_rng(seed))
        run(scene, _OneTickLate(expert), expert.duration_s)
        return expert.outcome(scene).reason


def _one(task: str, seed: int, work: str) -> dict:
    root = Path(work) / f"{task}-{seed}"
    root.mkdir()
    rig = root / "rig.yaml"
    rig.write_text(
        yaml.safe_dump(
            scale_cameras(yaml.safe_load(default_rig_path().read_text()), CAMERA_SCALE, "small"),
            sort_keys=False,
        )
    )
    started = time.perf_counter()
    summary = record_session(task, root / "session", seed, RecordConfig(camera_rate_hz=10.0), rig)
    convert_sessions([root / "session"], root / "demo.zarr", None, ConvertConfig())
    result, _ = replay_demonstration(DatasetReader.open(root / "demo.zarr"), 0, task, seed)
    late = _late_expert(task, seed, rig)
    return {
        "task": task,
        "seed": seed,
        "expert": summary.outcome.reason,
        "expert_success": summary.outcome.success,
        "replay": result.reason,
        "replay_success": result.success,
        "late_expert": late,
        "late_expert_success": late == summary.outcome.reason and summary.outcome.success,
        "wall_s": time.perf_counter() - started,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 per task")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    started = time.perf_counter()
    with (
        tempfile.TemporaryDirectory(prefix="transdex-bench-replay-") as work,
        cf.ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool,
    ):
        futures = [pool.submit(_one, task, seed, work) for task in args.tasks for seed in range(args.seeds)]
        episodes = []
        for done, future in enumerate(cf.as_completed(futures), 1):
            e = future.result()
            episodes.append(e)
            print(
                f"{done}/{len(futures)} {e['task']} seed {e['seed']}: expert {e['expert']}, replay {e['replay']}, "
                f"expert 10 ms late {e['late_expert']}",
                file=sys.stderr,
                flush=True,
            )
    episodes.sort(key=lambda e: (TASKS.index(e["task"]), e["seed"]))
    rows = {}
    for task in args.tasks:
        mine = [e for e in episodes if e["task"] == task]
        expert = [e for e in mine if e["expert_success"]]
        kept = sum(e["replay_success"] for e in expert)
        rows[task] = {
            "seeds": len(mine),
            "expert_successes": len(expert),
            "replay_successes": sum(e["replay_success"] for e in mine),
            "replay_on_expert_successes": kept,
            "ratio_to_baseline": kept / len(expert) if expert else None,
            "late_expert_on_expert_successes": sum(e["late_expert_success"] for e in expert),
            "replay_failures": [
                f"seed {e['seed']}: {e['replay']}" for e in expert if not e["replay_success"]
            ],
        }
    if args.json:
        print(
            json.dumps(
                {"tasks": rows, "episodes": episodes, "wall_s": time.perf_counter() - started}, sort_keys=True
            )
        )
        return
    print(
        f"{'task':<8}{'seeds':>6}{'expert (baseline)':>19}{'replay':>8}{'replay | expert ok':>20}{'ratio':>7}"
        f"{'10 ms late | expert ok':>24}  replay failures"
    )
    for task, r in rows.items():
        ratio = "-" if r["ratio_to_baseline"] is None else f"{r['ratio_to_baseline']:.2f}"
        print(
            f"{task:<8}{r['seeds']:>6}{r['expert_successes']:>19}{r['replay_successes']:>8}{r['replay_on_expert_successes']:>20}"
            f"{ratio:>7}{r['late_expert_on_expert_successes']:>24}  {', '.join(r['replay_failures']) or '-'}"
        )
    print(
        f"ratio = replay successes on the expert's successful seeds / expert successes; {time.perf_counter() - started:.0f} s"
    )


if __name__ == "__main__":
    main()
