"""The paper's Tables 1-3, re-run closed loop in the simulated rig: demonstrations -> dataset -> policies -> success.

Examples:
    .venv/bin/python benchmarks/paper_tables.py --out /tmp/tables              # the laptop budget (docs/results.md)
    .venv/bin/python benchmarks/paper_tables.py --out /tmp/tables --json
    .venv/bin/python benchmarks/paper_tables.py --out runs/tables --budget paper --device cuda --workers 1
    .venv/bin/python benchmarks/paper_tables.py --out /tmp/cpu --budget cpu --tasks shake \
        --policies privileged,dp3,transdex --table3 '' --max-steps 1000      # the diagnostic ladder's runs

Stages, each through the library calls the CLI commands make, and each reused when its output is already in
``--out`` (an interrupted run resumes):

1. rig: the default rig with its cameras scaled down by ``camera_scale`` (rendering bounds the simulation);
2. demonstrations: ``transdex sim record`` of each task's scripted expert from seed 0 up, keeping the first
   ``demos`` successful episodes (teleoperators keep their good demonstrations too), and ``recoveries`` more
   with DART recoveries (``--perturb perturb_m``) from seed ``RECOVERY_SEED`` up;
3. datasets: ``transdex convert`` of each task's demonstrations into ``<task>.zarr`` (``<task>-dart<N>.zarr``
   with N recoveries, its runs in ``runs/<task>-dart<N>-<policy>``);
4. pre-training: ``transdex gen-pretrain`` + ``transdex train pretrain`` for the encoder of the budget's preset
   (or ``--encoder``);
5. policies: ``transdex train policy`` of TransDex, its three ablations and the three baselines per task, each
   for ``steps`` steps of ``batch`` windows;
6. evaluation: ``transdex eval policy --sim`` on the same ``episodes`` seeds (1000 on) for every policy; TransDex
   also on unseen objects and under strong depth corruption (Table 3). The scripted expert on those seeds is the
   baseline every success rate is compared with (its ``x expert`` ratio).

The ``--workers`` processes share the work as it becomes ready: the seeds of a task are recorded side by side,
the converter spreads each dataset over all of them, the policies that need no pre-trained encoder train while
it pre-trains, and each policy is evaluated as soon as it is trained. Prints the three tables in the paper's
layout with the minute at which each stage was done (stages overlap), then one JSON object with ``--json``
(``wall_s``: the same, in seconds from the start).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import functools
import json
import multiprocessing
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from formats.rig import default_rig_path, scale_cameras
from transdex.keys import TASKS

TABLE1 = (("3D-ViTac", "vitac3d"), ("DP3", "dp3"), ("3DTacDex-P", "tacdex3d_p"), ("TransDex", "transdex"))
TABLE2 = (
    ("Ours w/o Diff. Pred.", "transdex_no_diff_pred"),
    ("Ours w/o Tac", "transdex_no_tactile"),
    ("Ours w/o Pre-train", "transdex_no_pretrain"),
    ("TransDex", "transdex"),
)
TABLE3 = (("Strong depth corruption", "strong_depth"), ("Unseen objects", "unseen_objects"))
TASK_TITLES = {"pour": "Pouring", "shake": "Shaking", "rotate": "Rotating"}
EVAL_SEED = 1000
RECOVERY_SEED = 200  # past the demonstrations' seeds (at most 3 x demos tried) and before EVAL_SEED
# The recoveries' push per task (docs/sim/experts.md): 5 mm knocks rotate's cup over in 12 of 14 seeds.
DART_PUSH_M = {"pour": 0.005, "shake": 0.005, "rotate": 0.002}


@dataclass(frozen=True)
class Budget:
    """What one run of the tables costs; ``None`` keeps the preset's own value."""

    preset: str  # the policies' network preset (tiny, fast, paper); pre-training uses the matching encoder
    demos: int  # successful demonstrations per task
    steps: int | None  # training steps per policy
    batch: int | None  # windows per training step
    episodes: int  # closed-loop episodes per task, policy and setting
    camera_scale: int  # cameras at 1/scale of the rig's pixels per side
    corpus_grasps: int  # pre-training corpus (x 4 noisy variants each)
    pretrain_steps: int | None
    # Successful demonstrations with DART recoveries per task, on top of ``demos`` (docs/results.md: on shake
    # they lift the privileged rung from 0 to 15% at the cpu budget).
    recoveries: int = 0
    perturb_m: float | None = None  # their offset's std (transdex sim record --perturb); None: DART_PUSH_M's
    # Evaluate every policy with ACT's whole-action temporal ensemble of this K (transdex eval policy
    # --temporal-ensemble); None: chunk by chunk. Its reports sit beside the plain ones (eval/<run>-<setting>-ensemble<K>).
    temporal_ensemble: float | None = None


BUDGETS = {
    # About an hour on 2 shared CPU cores (docs/results.md has the measured split).
    "laptop": Budget(
        preset="tiny",
        demos=8,
        steps=800,
        batch=16,
        episodes=5,
        camera_scale=4,
        corpus_grasps=64,
        pretrain_steps=200,
    ),
    # One policy on one task in under 45 minutes of one core (docs/training.md), 20 episodes per cell as the
    # paper's goal runs; the cpu encoder pre-trained for 600 steps on a 1000-grasp corpus (docs/pretraining.md:
    # the first 500 steps give most of the CD-L2); 30 plain demonstrations and 120 with DART recoveries, the
    # 150 on which TransDex met the pour and rotate goals (docs/results.md).
    "cpu": Budget(
        preset="cpu",
        demos=30,
        steps=None,
        batch=None,
        episodes=20,
        camera_scale=4,
        corpus_grasps=1000,
        pretrain_steps=600,
        recoveries=120,
    ),
    # The paper's scale: 10+ trials per task, the authors' network sizes and schedules; a GPU machine.
    "paper": Budget(
        preset="paper",
        demos=50,
        steps=None,
        batch=None,
        episodes=20,
        camera_scale=1,
        corpus_grasps=25_000,
        pretrain_steps=None,
    ),
}


POLICIES = sorted({name for _, name in TABLE1 + TABLE2})
TABLE3_SETTINGS = tuple(setting for _, setting in TABLE3)
PRIVILEGED = (
    "privileged"  # the diagnostic ladder's privileged-state policy (docs/results.md), shown under Table 1
)


# ------------------------------------------------------------------------------------------ stages


def write_rig(out: Path, scale: int) -> Path:
    path = out / "rig.yaml"
    document = scale_cameras(
        yaml.safe_load(default_rig_path().read_text()), scale, f"transdex-cameras-1-{scale}"
    )
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def record_seed(task: str, out: Path, rig: Path, seed: int, perturb_m: float = 0.0) -> Path | None:
    """``task``'s expert on ``seed`` as ``demos/<task>[-dart]-seed<N>``, or None when it failed (kept as
    ``<session>.failed`` so a resumed run does not record it again)."""
    from transdex.sim.perturbation import PerturbationConfig
    from transdex.sim.recorder import RecordConfig, record_session

    prefix = f"{task}-dart" if perturb_m > 0 else task
    session = out / "demos" / f"{prefix}-seed{seed}"
    failed = out / "demos" / f"{prefix}-seed{seed}.failed"
    if failed.exists():
        return None
    if (session / "session.json").exists():
        return session
    # Cameras at the dataset's 10 Hz: conversion would drop the other frames anyway.
    config = RecordConfig(
        camera_rate_hz=10.0,
        perturbation=PerturbationConfig(position_std_m=perturb_m) if perturb_m > 0 else None,
    )
    summary = record_session(task, session, seed, config, rig)
    if not summary.outcome.success:
        shutil.rmtree(session)
        failed.write_text(summary.outcome.reason + "\n")
        return None
    return session


def record_demos(
    task: str,
    out: Path,
    rig: Path,
    demos: int,
    first_seed: int = 0,
    perturb_m: float = 0.0,
    pool: cf.Executor | None = None,
) -> list[Path]:
    """The first ``demos`` successful sessions of ``task``'s expert from ``first_seed`` up (at most 3x as many
    tried); with ``perturb_m`` > 0, demonstrations with DART recoveries (``<task>-dart-seed<N>``).

    With a ``pool``, the seeds still needed are recorded side by side, a round at a time: each round tries
    exactly as many seeds as successes are missing, so the seeds recorded and kept are those of one by one.
    """
    kept: list[Path] = []
    seed, last = first_seed, first_seed + 3 * demos
    while len(kept) < demos and seed < last:
        seeds = range(seed, min(seed + demos - len(kept), last))
        one = functools.partial(record_seed, task, out, rig, perturb_m=perturb_m)
        sessions = (pool.map if pool is not None else map)(one, seeds)
        kept += [session for session in sessions if session is not None]
        seed = seeds.stop
    return kept


def convert_task(name: str, sessions: list[Path], out: Path, workers: int = 1) -> Path:
    from transdex.pipeline.config import ConvertConfig
    from transdex.pipeline.convert import convert_sessions

    dataset = out / f"{name}.zarr"
    summary = convert_sessions(
        sessions, dataset, None, ConvertConfig(), append=dataset.exists(), workers=workers
    )
    if summary.failed:
        raise RuntimeError(f"{name}: {summary.failed[0].session}: {summary.failed[0].error}")
    return dataset


def pretrain_encoder(out: Path, budget: Budget, device: str, workers: int) -> Path:
    """encoder.pt for the budget's preset: corpus, then pre-training with the preset's encoder."""
    import torch

    from transdex.corpus.generate import CorpusConfig, generate_corpus
    from transdex.corpus.queries import QueryConfig
    from transdex.models.registry import policy_config
    from transdex.training import pretrain

    encoder = out / "pretrain" / "encoder.pt"
    if encoder.exists():
        return encoder
    torch.set_num_threads(1)  # it shares the cores with the trainings that need no encoder
    corpus = out / "corpus.zarr"
    generate_corpus(
        corpus, CorpusConfig(), budget.corpus_grasps, seed=0, workers=workers, resume=corpus.exists()
    )
    model = policy_config("transdex", budget.preset).encoder
    config = pretrain.preset("paper" if budget.preset == "paper" else "cpu")
    if model != config.model:  # the tiny preset: the cpu schedule with the tiny encoder and fewer queries
        config = dataclasses.replace(
            config,
            model=model,
            data=dataclasses.replace(
                config.data,
                num_input_points=model.num_points,
                queries=QueryConfig(num_positive=64, num_negative=448),
            ),
        )
    if budget.pretrain_steps is not None:
        config = dataclasses.replace(
            config, loop=dataclasses.replace(config.loop, total_steps=budget.pretrain_steps)
        )
    pretrain.train_pretrain(
        config, corpus, out / "pretrain", resume=(out / "pretrain" / "checkpoint.pt").exists(), device=device
    )
    return encoder


def uses_encoder(policy: str, preset: str) -> bool:
    from transdex.models.registry import policy_config

    return getattr(policy_config(policy, preset), "pretrained_encoder", False)


def train_one(
    name: str,
    task: str,
    dataset: Path,
    out: Path,
    budget: Budget,
    encoder: Path | None,
    device: str,
    max_steps: int | None = None,
) -> Path:
    import torch

    from transdex.training.policy import policy_train_config, train_policy

    torch.set_num_threads(1)  # workers share the cores
    run = out / "runs" / f"{dataset.stem}-{name}"  # the dataset's name: <task> or <task>-dart<N>
    if (run / "policy.pt").exists():
        return run / "policy.pt"
    config = policy_train_config(name, budget.preset, encoder if uses_encoder(name, budget.preset) else None)
    loop = config.loop
    loop = dataclasses.replace(
        loop,
        total_steps=budget.steps or loop.total_steps,
        batch_size=budget.batch or loop.batch_size,
        log_every=max(1, min(loop.log_every, (budget.steps or loop.total_steps) // 10)),
    )
    config = dataclasses.replace(config, loop=loop)
    train_policy(
        config, dataset, run, max_steps=max_steps, resume=(run / "checkpoint.pt").exists(), device=device
    )
    return run / "policy.pt"


def evaluate_one(
    checkpoint: Path,
    task: str,
    setting: str,
    episodes: int,
    out: Path,
    device: str,
    temporal_ensemble: float | None = None,
) -> dict[str, Any]:
    import torch

    from transdex.evaluation.closed_loop import ClosedLoopConfig, evaluate_closed_loop

    torch.set_num_threads(1)
    suffix = "" if temporal_ensemble is None else f"-ensemble{temporal_ensemble:g}"
    folder = out / "eval" / f"{checkpoint.parent.name}-{setting}{suffix}"
    if (folder / "report.json").exists():
        return json.loads((folder / "report.json").read_text())
    config = ClosedLoopConfig(
        task=task,
        episodes=episodes,
        seed=EVAL_SEED,
        setting=setting,
        rrd_episodes=1,
        temporal_ensemble=temporal_ensemble,
    )
    return evaluate_closed_loop(checkpoint, config, out_dir=folder, device=device).to_dict(timings=False)


def expert_one(task: str, episodes: int, setting: str) -> dict[str, Any]:
    """The scripted expert on the evaluation seeds: the baseline of each table (its sensors play no part,
    so only ``unseen_objects`` changes it)."""
    from transdex.sim.experts.registry import UNSEEN_CATEGORIES
    from transdex.sim.recorder import evaluate_expert

    categories = UNSEEN_CATEGORIES[task] if setting == "unseen_objects" else None
    outcomes = [evaluate_expert(task, EVAL_SEED + i, categories=categories) for i in range(episodes)]
    successes = sum(o.success for o in outcomes)
    return {
        "successes": successes,
        "episodes": episodes,
        "success_rate": successes / episodes,
        "failure_modes": sorted(o.reason for o in outcomes if not o.success),
    }


# ------------------------------------------------------------------------------------------ tables


def _cell(result: dict[str, Any] | None) -> str:
    if result is None:
        return "-"
    n = len(result["episodes"])
    k = sum(e["success"] for e in result["episodes"])
    return f"{100 * k / n:.0f}% ({k}/{n})"


def _rate(result: dict[str, Any] | None) -> float | None:
    return None if result is None else result["success_rate"]


def _table(
    title: str,
    header: str,
    rows: list[tuple[str, list[dict[str, Any] | None]]],
    tasks: list[str],
    baselines: list[tuple[str, dict[str, dict[str, Any]]]],
) -> str:
    """One table; ``x expert`` divides each row's average by the first baseline's."""
    head = f"| {header} | " + " | ".join(TASK_TITLES[t] for t in tasks) + " | Avg | x expert |"
    lines = [f"### {title}", "", head, "|" + "---|" * (len(tasks) + 3)]
    expert_avg = sum(baselines[0][1][t]["success_rate"] for t in tasks) / len(tasks)
    for label, results in rows:
        rates = [_rate(r) for r in results]
        avg = None if None in rates else sum(rates) / len(rates)  # type: ignore[arg-type]
        ratio = "-" if avg is None or expert_avg == 0 else f"{avg / expert_avg:.2f}"
        lines.append(
            f"| {label} | "
            + " | ".join(_cell(r) for r in results)
            + f" | {'-' if avg is None else f'{100 * avg:.0f}%'} | {ratio} |"
        )
    for label, expert in baselines:
        average = sum(expert[t]["success_rate"] for t in tasks) / len(tasks)
        lines.append(
            f"| {label} | "
            + " | ".join(
                f"{100 * expert[t]['success_rate']:.0f}% ({expert[t]['successes']}/{expert[t]['episodes']})"
                for t in tasks
            )
            + f" | {100 * average:.0f}% | {average / expert_avg if expert_avg else 0:.2f} |"
        )
    return "\n".join(lines)


def render_tables(
    results: dict[str, dict[str, dict[str, Any]]],
    expert: dict[str, dict[str, dict[str, Any]]],
    tasks: list[str],
) -> str:
    """The three tables (Markdown). ``results[setting][f"{task}-{policy}"]`` is a closed-loop report,
    ``expert[setting][task]`` the scripted expert's record on the same seeds."""
    seen = results["seen"]
    rung = (
        [("Privileged state (diagnostic)", PRIVILEGED)]
        if any(k.endswith(f"-{PRIVILEGED}") for k in seen)
        else []
    )
    table1 = [(label, [seen.get(f"{t}-{name}") for t in tasks]) for label, name in (*TABLE1, *rung)]
    table2 = [(label, [seen.get(f"{t}-{name}") for t in tasks]) for label, name in TABLE2]
    table3 = [(label, [results[setting].get(f"{t}-transdex") for t in tasks]) for label, setting in TABLE3]
    baseline = [("Scripted expert (baseline)", expert["seen"])]
    return "\n\n".join(
        [
            _table(
                "Table 1: success rate of TransDex and baseline policies", "Method", table1, tasks, baseline
            ),
            _table("Table 2: success rate of the ablations", "Method", table2, tasks, baseline),
            _table(
                "Table 3: TransDex under perturbations and on unseen objects",
                "Settings",
                table3,
                tasks,
                baseline
                + [("Scripted expert, unseen objects", expert[s]) for s in expert if s == "unseen_objects"],
            ),
        ]
    )


# ------------------------------------------------------------------------------------------ main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, required=True, help="working folder (reused: an interrupted run resumes)"
    )
    parser.add_argument("--budget", choices=sorted(BUDGETS), default="laptop")
    for name, kind in (
        ("demos", int),
        ("steps", int),
        ("batch", int),
        ("episodes", int),
        ("camera-scale", int),
        ("corpus-grasps", int),
        ("pretrain-steps", int),
        ("recoveries", int),
        ("perturb-m", float),
        ("temporal-ensemble", float),
        ("preset", str),
    ):
        parser.add_argument(f"--{name}", type=kind, default=None, help="override the budget's value")
    parser.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="stop each policy run at this step of its schedule (policy.pt from there; resumable)",
    )
    parser.add_argument(
        "--tasks", default=",".join(TASKS), help="comma-separated subset of pour,shake,rotate"
    )
    parser.add_argument(
        "--policies", default=",".join(POLICIES), help="comma-separated subset of the tables' policies"
    )
    parser.add_argument(
        "--table3",
        default=",".join(TABLE3_SETTINGS),
        help="comma-separated Table 3 settings TransDex is also evaluated in ('' for none)",
    )
    parser.add_argument(
        "--encoder", type=Path, default=None, help="encoder.pt to use instead of pre-training one"
    )
    parser.add_argument(
        "--workers", type=int, default=2, help="processes for recording, training and evaluation"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", action="store_true", help="also print one JSON object with every number")
    args = parser.parse_args()
    overrides = {
        f.name: getattr(args, f.name) for f in dataclasses.fields(Budget) if getattr(args, f.name) is not None
    }
    budget = dataclasses.replace(BUDGETS[args.budget], **overrides)
    tasks = [t for t in args.tasks.split(",") if t]
    if unknown := sorted(set(tasks) - set(TASKS)):
        parser.error(f"--tasks: unknown task {unknown[0]!r}, expected some of {', '.join(TASKS)}")
    policies = [p for p in args.policies.split(",") if p]
    if unknown := sorted(set(policies) - set(POLICIES) - {PRIVILEGED}):
        parser.error(
            f"--policies: unknown policy {unknown[0]!r}, expected some of {', '.join(POLICIES)} "
            f"(or the diagnostic {PRIVILEGED})"
        )
    table3 = [s for s in args.table3.split(",") if s]
    if unknown := sorted(set(table3) - set(TABLE3_SETTINGS)):
        parser.error(
            f"--table3: unknown setting {unknown[0]!r}, expected some of {', '.join(TABLE3_SETTINGS)}"
        )
    expert_settings = ["seen"] + [
        s for s in table3 if s == "unseen_objects"
    ]  # sensing does not change the expert
    out: Path = args.out
    (out / "demos").mkdir(parents=True, exist_ok=True)
    (out / "budget.json").write_text(json.dumps(dataclasses.asdict(budget), indent=2) + "\n")
    walls: dict[str, float] = {}  # stage -> seconds from the start to when it was done (stages overlap)
    started = time.perf_counter()

    def done(stage: str) -> None:
        walls[stage] = time.perf_counter() - started
        print(f"{stage}: done at {walls[stage] / 60:.1f} min", file=sys.stderr, flush=True)

    context = multiprocessing.get_context("forkserver")
    with cf.ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
        rig = write_rig(out, budget.camera_scale)
        demos = {t: record_demos(t, out, rig, budget.demos, pool=pool) for t in tasks}
        done("demonstrations")
        if budget.recoveries:
            for t in tasks:  # an expert that cannot recover from the push on 3x as many seeds comes up short
                push = DART_PUSH_M[t] if budget.perturb_m is None else budget.perturb_m
                recoveries = record_demos(t, out, rig, budget.recoveries, RECOVERY_SEED, push, pool=pool)
                print(f"{t}: {len(recoveries)} of {budget.recoveries} recoveries", file=sys.stderr)
                demos[t] += recoveries
            done("recoveries")
        suffix = f"-dart{budget.recoveries}" if budget.recoveries else ""
        # One task at a time with the converter's own workers: a single task still uses every core.
        datasets = {t: convert_task(t + suffix, demos[t], out, args.workers) for t in tasks}
        done("conversion")

        # The policies without the pre-trained encoder train while it pre-trains; the others start when it is
        # there, and every policy is evaluated as soon as it is trained.
        def train(task: str, policy: str, encoder: Path | None) -> cf.Future:
            return pool.submit(
                train_one, policy, task, datasets[task], out, budget, encoder, args.device, args.max_steps
            )

        needs_encoder = {p for p in policies if uses_encoder(p, budget.preset)}
        if needs_encoder and not args.encoder:
            pretraining = pool.submit(pretrain_encoder, out, budget, args.device, 1)
        training = {train(t, p, None): (t, p) for t in tasks for p in policies if p not in needs_encoder}
        if needs_encoder:
            encoder = args.encoder or pretraining.result()
            done("pre-training")
            training |= {train(t, p, encoder): (t, p) for t in tasks for p in policies if p in needs_encoder}
        settings = {p: ["seen"] + (table3 if p == "transdex" else []) for p in policies}
        evaluation = {
            pool.submit(expert_one, t, budget.episodes, s): ("expert", t, s)
            for t in tasks
            for s in expert_settings
        }
        for future in cf.as_completed(training):
            task, policy = training[future]
            checkpoint = future.result()
            evaluation |= {
                pool.submit(
                    evaluate_one,
                    checkpoint,
                    task,
                    s,
                    budget.episodes,
                    out,
                    args.device,
                    budget.temporal_ensemble,
                ): (s, task, policy)
                for s in settings[policy]
            }
        done("training")
        evaluated = {evaluation[future]: future.result() for future in cf.as_completed(evaluation)}
        done("evaluation")
    walls["total"] = time.perf_counter() - started

    expert = {s: {t: evaluated[("expert", t, s)] for t in tasks} for s in expert_settings}
    results: dict[str, dict[str, Any]] = {s: {} for s in ["seen", *(s for _, s in TABLE3)]}
    for (setting, task, policy), report in evaluated.items():
        if setting != "expert":
            results[setting][f"{task}-{policy}"] = report
    tables = render_tables(results, expert, tasks)
    timing = " | ".join(f"{stage} done at {seconds / 60:.1f} min" for stage, seconds in walls.items())
    budget_line = ", ".join(f"{k} {v}" for k, v in dataclasses.asdict(budget).items())
    print(
        f"Budget ({args.budget}): {budget_line}; {args.workers} workers on {args.device}\n\n{tables}\n\nWall time: {timing}"
    )
    (out / "tables.md").write_text(f"{tables}\n\nWall time: {timing}\n")
    if args.json:
        summary = {
            "budget": dataclasses.asdict(budget),
            "tasks": tasks,
            "wall_s": walls,
            "expert": expert,
            "success": {
                s: {
                    k: {
                        "rate": r["success_rate"],
                        "ci95": r["success_ci95"],
                        "failure_modes": r["failure_modes"],
                    }
                    for k, r in v.items()
                }
                for s, v in results.items()
            },
        }
        print(json.dumps(summary, sort_keys=True))


if __name__ == "__main__":
    main()
