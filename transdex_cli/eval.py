"""`transdex eval`: reconstruction quality of a pre-training run, offline action errors of a policy."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import print_json, progress_bars, reported_errors, stderr, stdout

app = typer.Typer(help="Evaluate reconstruction or a policy, offline or closed-loop in simulation.", no_args_is_help=True)

CLOSED_LOOP_ISSUE = 9

Json = Annotated[bool, typer.Option("--json", help="Print one JSON object with the result.")]
Device = Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1.")]


@app.command("recon")
def recon(
    checkpoint: Annotated[Path, typer.Option(exists=True, dir_okay=False, help="checkpoint.pt of a pre-training run.")],
    corpus: Annotated[Path, typer.Option(exists=True, file_okay=False, help="corpus.zarr from gen-pretrain.")],
    split: Annotated[str, typer.Option(help="train, val, test_unseen_shapes, test_unseen_category or test.")] = "test",
    mask_ratio: Annotated[float | None, typer.Option(min=0.0, max=0.99,
                                                     help="Patches masked; default: the model's 0.7.")] = None,
    max_samples: Annotated[int | None, typer.Option(min=1, help="Score only the split's first N samples.")] = None,
    sweep: Annotated[bool, typer.Option(help="Also sweep the mask ratio from 0 to 0.9 (table + plot).")] = True,
    device: Device = "cpu", json_output: Json = False,
) -> None:
    """Score reconstructions (CD-L2, F-score) of a corpus split; writes report.md beside the checkpoint.

    Examples:

        transdex eval recon --checkpoint runs/pre/checkpoint.pt --corpus out/corpus.zarr --split test

        transdex eval recon --checkpoint runs/pre/checkpoint.pt --corpus out/corpus.zarr --max-samples 40 --no-sweep --json
    """
    from transdex.evaluation.recon import ReconEvalConfig, evaluate_recon

    with reported_errors(), progress_bars(enabled=not json_output) as bars:
        report = evaluate_recon(checkpoint, corpus, split, mask_ratio, config=ReconEvalConfig(max_samples=max_samples),
                                sweep=sweep, device=device, progress=lambda done, total: bars(f"{split} samples", done, total))
    if json_output:
        print_json(report.to_dict())
        return
    stdout.print(f"{split}: CD-L2 {report.overall.cd_l2:.4g}, F-score {report.overall.f_score:.3f} over "
                 f"{report.overall.count} samples at mask ratio {report.mask_ratio:.2f} -> {report.report_path}")


def _closed_loop_pending(value: str | None) -> None:
    if value is not None:
        stderr.print(f"transdex eval policy --sim: closed-loop evaluation is issue #{CLOSED_LOOP_ISSUE}, "
                     "not available yet", highlight=False, soft_wrap=True)
        raise typer.Exit(code=2)


@app.command("policy")
def policy(
    checkpoint: Annotated[Path, typer.Option(exists=True, dir_okay=False, help="policy.pt of a policy run.")],
    dataset: Annotated[Path, typer.Option(exists=True, file_okay=False, help="Dataset zarr from convert.")],
    split: Annotated[str, typer.Option(help="val or train (the run's episodes), or all.")] = "val",
    sim: Annotated[str | None, typer.Option("--sim", is_eager=True, callback=_closed_loop_pending,
                                            help="Closed loop in the simulated rig on this task (issue #9).")] = None,
    device: Device = "cpu", json_output: Json = False,
) -> None:
    """Score a policy's action chunks against the recorded actions (arm mm / deg, hand deg, per step and task).

    Writes report.md, report.json and per_step.png to offline_<split>/ beside the checkpoint.

    Examples:

        transdex eval policy --checkpoint runs/dp3/policy.pt --dataset out/samples.zarr --split val

        transdex eval policy --checkpoint runs/dp3/policy.pt --dataset out/samples.zarr --split all --json
    """
    from transdex.evaluation.policy_offline import evaluate_policy_offline

    with reported_errors(), progress_bars(enabled=not json_output) as bars:
        report = evaluate_policy_offline(checkpoint, dataset, split, device=device,
                                         progress=lambda done, total: bars(f"{split} windows", done, total))
    if json_output:
        print_json(report.to_dict())
        return
    o = report.overall
    stdout.print(f"{report.policy} on {split} ({report.num_samples} windows): arm {o.arm_position_mm:.1f} mm, "
                 f"{o.arm_rotation_deg:.2f} deg; hand {o.hand_joint_deg:.2f} deg -> {report.report_path}")
