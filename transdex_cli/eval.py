"""`transdex eval`: reconstruction quality of a pre-training run, offline action errors of a policy."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from transdex_cli.common import (
    CorpusSplit,
    EpisodeSplit,
    Json,
    Precision,
    Setting,
    Task,
    print_json,
    progress_bars,
    reported_errors,
    stdout,
    usage_error,
)

if TYPE_CHECKING:
    from transdex.evaluation.closed_loop import ClosedLoopConfig

app = typer.Typer(
    help="Evaluate reconstruction or a policy, offline or closed-loop in simulation.", no_args_is_help=True
)


Device = Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1.")]


@app.command("recon")
def recon(
    checkpoint: Annotated[
        Path, typer.Option(exists=True, dir_okay=False, help="checkpoint.pt of a pre-training run.")
    ],
    corpus: Annotated[
        Path, typer.Option(exists=True, file_okay=False, help="corpus.zarr from gen-pretrain.")
    ],
    split: Annotated[
        CorpusSplit, typer.Option(help="Corpus split (test: both unseen splits).")
    ] = CorpusSplit("test"),
    mask_ratio: Annotated[
        float | None, typer.Option(min=0.0, max=0.99, help="Patches masked; default: the model's 0.7.")
    ] = None,
    max_samples: Annotated[
        int | None, typer.Option(min=1, help="Score only the split's first N samples.")
    ] = None,
    sweep: Annotated[
        bool, typer.Option(help="Also sweep the mask ratio from 0 to 0.9 (table + plot).")
    ] = True,
    device: Device = "cpu",
    json_output: Json = False,
) -> None:
    """Score reconstructions (CD-L2, F-score) of a corpus split; writes report.md beside the checkpoint.

    Examples:

        transdex eval recon --checkpoint runs/pre/checkpoint.pt --corpus out/corpus.zarr --split test

        transdex eval recon --checkpoint runs/pre/checkpoint.pt --corpus out/corpus.zarr --max-samples 40 --no-sweep --json
    """
    from transdex.evaluation.recon import ReconEvalConfig, evaluate_recon

    with reported_errors(), progress_bars(enabled=not json_output) as bars:
        report = evaluate_recon(
            checkpoint,
            corpus,
            split.value,
            mask_ratio,
            config=ReconEvalConfig(max_samples=max_samples),
            sweep=sweep,
            device=device,
            progress=lambda done, total: bars(f"{split} samples", done, total),
        )
    if json_output:
        print_json(report.to_dict())
        return
    stdout.print(
        f"{split}: CD-L2 {report.overall.cd_l2:.4g}, F-score {report.overall.f_score:.3f} over "
        f"{report.overall.count} samples at mask ratio {report.mask_ratio:.2f} -> {report.report_path}"
    )


@app.command("policy")
def policy(
    checkpoint: Annotated[Path, typer.Option(exists=True, dir_okay=False, help="policy.pt of a policy run.")],
    dataset: Annotated[
        Path | None,
        typer.Option(
            exists=True,
            file_okay=False,
            help="Dataset zarr from convert; with --sim, default: the one trained on.",
        ),
    ] = None,
    split: Annotated[
        EpisodeSplit, typer.Option(help="Offline: val or train (the run's episodes), or all.")
    ] = EpisodeSplit("val"),
    sim: Annotated[
        Task | None, typer.Option("--sim", help="Closed loop in the simulated rig on this task.")
    ] = None,
    episodes: Annotated[int, typer.Option(min=1, help="--sim: episodes to run.")] = 10,
    seed: Annotated[int, typer.Option(help="--sim: seed of the first episode (episode i: seed + i).")] = 1000,
    setting: Annotated[Setting, typer.Option(help="--sim: objects and sensing (docs/results.md).")] = Setting(
        "seen"
    ),
    rrd_episodes: Annotated[
        int, typer.Option(min=0, help="--sim: write a Rerun recording of the first N episodes.")
    ] = 1,
    action_steps: Annotated[
        int | None, typer.Option(min=1, help="--sim: actions executed per chunk (default pred_T).")
    ] = None,
    time_limit: Annotated[
        float, typer.Option(min=1.0, help="--sim: episode length over the expert's own duration.")
    ] = 1.5,
    temporal_ensemble: Annotated[
        float | None,
        typer.Option(
            help="--sim: a chunk every frame, overlapping chunks averaged with weights exp(-K i), i = 0 the "
            "oldest (ACT's temporal ensemble; 0.01 is ACT's K).",
            metavar="K",
        ),
    ] = None,
    ensemble_arm_only: Annotated[
        bool,
        typer.Option(help="--temporal-ensemble: average the arm only; the hand runs chunk by chunk."),
    ] = False,
    ensemble_hand: Annotated[
        float | None,
        typer.Option(
            help="--temporal-ensemble: the hand's own K (default: the arm's, --temporal-ensemble's).",
            metavar="K",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(file_okay=False, help="--sim: report folder (default beside the checkpoint)."),
    ] = None,
    server: Annotated[
        str | None,
        typer.Option(
            help="--sim: step the policy through a transdex serve at HOST:PORT (serving --checkpoint).",
        ),
    ] = None,
    token: Annotated[
        str | None, typer.Option(envvar="TRANSDEX_SERVE_TOKEN", help="--server: the server's shared token.")
    ] = None,
    precision: Annotated[
        Precision,
        typer.Option(help="int8: quantised CPU inference (offline: also its distance from fp32)."),
    ] = Precision("fp32"),
    device: Device = "cpu",
    json_output: Json = False,
) -> None:
    """Score a policy offline against the recorded actions, or closed loop in the simulated rig (--sim).

    Offline (arm mm / deg, hand deg, per step and task) writes report.md, report.json and per_step.png to
    offline_<split>/ beside the checkpoint. Closed loop runs the episodes in simulation through the
    recordings' sensor models and writes report.md, report.json and rollout_<seed>.rrd to
    closed_loop/<task>-<setting>/ beside the checkpoint (with --precision int8: offline_<split>_int8/,
    closed_loop/<task>-<setting>-int8/).

    Examples:

        transdex eval policy --checkpoint runs/dp3/policy.pt --dataset out/samples.zarr --split val

        transdex eval policy --checkpoint runs/pour/policy.pt --sim pour --episodes 20 --seed 1000 --json

        transdex eval policy --checkpoint runs/pour/policy.pt --sim pour --setting unseen_objects

        transdex eval policy --checkpoint runs/pour/policy.pt --sim pour --server 127.0.0.1:50051

        transdex eval policy --checkpoint runs/shake/policy.pt --sim shake --temporal-ensemble 0.01

        transdex eval policy --checkpoint runs/shake/policy.pt --sim shake --temporal-ensemble -0.5 --ensemble-hand 0.2

        transdex eval policy --checkpoint runs/pour/policy.pt --dataset out/samples.zarr --precision int8
    """
    if temporal_ensemble is not None and action_steps not in (None, 1):
        raise usage_error("--temporal-ensemble", "asks for a chunk every frame: leave --action-steps out")
    if temporal_ensemble is None and (ensemble_arm_only or ensemble_hand is not None):
        name = "--ensemble-arm-only" if ensemble_arm_only else "--ensemble-hand"
        raise usage_error(name, "only with --temporal-ensemble")
    if ensemble_arm_only and ensemble_hand is not None:
        raise usage_error("--ensemble-hand", "the hand is not averaged with --ensemble-arm-only")
    if server is not None and precision.value != "fp32":
        raise usage_error("--precision", "set it on the server (transdex serve --precision)")
    if sim is not None:
        from transdex.evaluation.closed_loop import ClosedLoopConfig

        with reported_errors():
            config = ClosedLoopConfig(
                task=sim.value,
                episodes=episodes,
                seed=seed,
                setting=setting.value,
                rrd_episodes=rrd_episodes,
                action_steps=action_steps,
                time_limit=time_limit,
                precision=precision.value,
                temporal_ensemble=temporal_ensemble,
                ensemble_arm_only=ensemble_arm_only,
                ensemble_hand=ensemble_hand,
            )
        _closed_loop(checkpoint, dataset, config, out, device, json_output, server, token)
        return
    if server is not None:
        raise usage_error("--server", "only with --sim")
    if dataset is None:
        raise usage_error("--dataset", "required without --sim")
    from transdex.evaluation.policy_offline import evaluate_policy_offline

    with reported_errors(), progress_bars(enabled=not json_output) as bars:
        report = evaluate_policy_offline(
            checkpoint,
            dataset,
            split.value,
            device=device,
            progress=lambda done, total: bars(f"{split} windows", done, total),
            precision=precision.value,
        )
    if json_output:
        print_json(report.to_dict())
        return
    o = report.overall
    stdout.print(
        f"{report.policy} on {split} ({report.num_samples} windows): arm {o.arm_position_mm:.1f} mm, "
        f"{o.arm_rotation_deg:.2f} deg; hand {o.hand_joint_deg:.2f} deg -> {report.report_path}"
    )
    if report.against_fp32 is not None:
        d = report.against_fp32
        stdout.print(
            f"{report.precision} against fp32, mean / max: arm {d['arm_position_mm_mean']:.2f} / "
            f"{d['arm_position_mm_max']:.2f} mm; hand {d['hand_joint_deg_mean']:.3f} / {d['hand_joint_deg_max']:.3f} deg"
        )


def _closed_loop(
    checkpoint: Path,
    dataset: Path | None,
    config: ClosedLoopConfig,
    out: Path | None,
    device: str,
    json_output: bool,
    server: str | None,
    token: str | None,
) -> None:
    from transdex.evaluation.closed_loop import evaluate_closed_loop

    with reported_errors(), progress_bars(enabled=not json_output) as bars:
        with contextlib.ExitStack() as stack:
            remote = None
            if server is not None:
                from transdex.client import RemotePolicy

                # The server must serve this very checkpoint (its sha256 is checked).
                remote = stack.enter_context(
                    RemotePolicy(
                        server,
                        config.seed,
                        config.policy_action_steps,
                        token=token,
                        expect_checkpoint=checkpoint,
                    )
                )
            report = evaluate_closed_loop(
                checkpoint,
                config,
                dataset,
                out,
                device=device,
                progress=lambda done, total: bars(f"{config.task} episodes", done, total),
                policy=remote,
            )
    if json_output:
        print_json(report.to_dict())
        return
    low, high = report.success_ci95
    modes = ", ".join(f"{k} {v}" for k, v in report.failure_modes.items()) or "none"
    stdout.print(
        f"{report.policy} on {config.task} ({config.setting}): {report.success_rate:.0%} success over "
        f"{config.episodes} episodes (95% CI {low:.0%}-{high:.0%}); failures: {modes}; {report.wall_s:.0f} s -> {report.report_path}"
    )
