"""`transdex train`: pre-train the reconstruction network, or train a policy on a converted dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import (
    Json,
    PolicyName,
    print_json,
    progress_bars,
    reported_errors,
    stdout,
    usage_error,
)

app = typer.Typer(help="Train the reconstruction pre-training network or a policy.", no_args_is_help=True)

ConfigFile = Annotated[
    Path | None,
    typer.Option(
        "--config", exists=True, dir_okay=False, help="Config JSON (missing keys take the preset's values)."
    ),
]
Overrides = Annotated[
    list[str] | None, typer.Option("--set", help="Override a setting: --set optim.lr=1e-4 (repeatable).")
]
MaxSteps = Annotated[
    int | None, typer.Option(min=1, help="Stop after this many steps (the schedule is unchanged).")
]
Resume = Annotated[bool, typer.Option("--resume", help="Continue the run in --out from its checkpoint.")]
Device = Annotated[str, typer.Option(help="torch device: cpu, cuda, cuda:1.")]


def _report(summary, json_output: bool, what: str) -> None:
    if json_output:
        print_json(summary.to_dict())
        return
    losses = ", ".join(f"{k} {v:.4g}" for k, v in summary.last_metrics.items() if k.endswith("loss"))
    stdout.print(
        f"{what}: step {summary.step}/{summary.total_steps} in {summary.run_dir} ({losses}; "
        f"{summary.samples_per_s:.1f} samples/s)"
    )


@app.command("pretrain")
def pretrain(
    corpus: Annotated[
        Path, typer.Option(exists=True, file_okay=False, help="corpus.zarr from gen-pretrain.")
    ],
    out: Annotated[
        Path, typer.Option(file_okay=False, help="Run folder (config, metrics, checkpoint, encoder.pt).")
    ],
    preset: Annotated[str | None, typer.Option(help="cpu (default) or paper; ignored with --config.")] = None,
    config_file: ConfigFile = None,
    overrides: Overrides = None,
    max_steps: MaxSteps = None,
    resume: Resume = False,
    device: Device = "cpu",
    json_output: Json = False,
) -> None:
    """Pre-train the reconstruction network on a corpus; writes the run folder and its encoder.pt.

    Examples:

        transdex train pretrain --corpus out/corpus.zarr --out runs/pre --preset cpu --max-steps 200

        transdex train pretrain --corpus out/corpus.zarr --out runs/pre --resume
    """
    from transdex.config import apply_overrides, load_config
    from transdex.training.pretrain import PretrainConfig, train_pretrain
    from transdex.training.pretrain import preset as pretrain_preset

    with reported_errors(), progress_bars(enabled=not json_output) as bars:
        config = None
        if not (resume and preset is None and config_file is None and not overrides):
            base = (
                load_config(PretrainConfig, config_file) if config_file else pretrain_preset(preset or "cpu")
            )
            config = apply_overrides(base, overrides or [])
        summary = train_pretrain(
            config,
            corpus,
            out,
            max_steps=max_steps,
            resume=resume,
            device=device,
            progress=lambda done, total, _: bars("pre-training steps", done, total),
        )
    _report(summary, json_output, "pre-trained")


@app.command("policy")
def policy(
    dataset: Annotated[Path, typer.Option(exists=True, file_okay=False, help="Dataset zarr from convert.")],
    out: Annotated[
        Path, typer.Option(file_okay=False, help="Run folder (config, metrics, checkpoint, policy.pt).")
    ],
    policy_name: Annotated[
        PolicyName | None, typer.Option("--policy", help="The policy (docs/policies.md).")
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            help="paper (default), fast (TransDex variants), cpu (trains on 2 cores within the hour) or tiny; ignored with --config."
        ),
    ] = None,
    pretrained: Annotated[
        Path | None,
        typer.Option(
            exists=True, dir_okay=False, help="encoder.pt of a pre-training run (TransDex variants)."
        ),
    ] = None,
    config_file: ConfigFile = None,
    overrides: Overrides = None,
    max_steps: MaxSteps = None,
    resume: Resume = False,
    device: Device = "cpu",
    json_output: Json = False,
) -> None:
    """Train a policy (TransDex, an ablation or a baseline) on a dataset; writes the run folder and policy.pt.

    Examples:

        transdex train policy --dataset out/samples.zarr --policy dp3 --out runs/dp3 --preset tiny --max-steps 20

        transdex train policy --dataset out/samples.zarr --policy transdex --pretrained runs/pre/encoder.pt --out runs/td

        transdex train policy --dataset out/samples.zarr --out runs/dp3 --resume
    """
    from transdex.config import apply_overrides, load_config
    from transdex.training.policy import PolicyTrainConfig, policy_train_config, train_policy

    with reported_errors(), progress_bars(enabled=not json_output) as bars:
        config = None
        if not (
            resume
            and policy_name is None
            and preset is None
            and config_file is None
            and pretrained is None
            and not overrides
        ):
            if config_file is None and policy_name is None:
                raise usage_error("--policy", "needed (or --config FILE, or --resume)")
            named = [f"policy={policy_name.value}"] if policy_name else []
            named += [f"pretrained_encoder={pretrained}"] if pretrained else []
            base = (
                load_config(PolicyTrainConfig, config_file)
                if config_file
                else policy_train_config(policy_name.value, preset or "paper", pretrained)
            )
            config = apply_overrides(base, [*named, *(overrides or [])])
        summary = train_policy(
            config,
            dataset,
            out,
            max_steps=max_steps,
            resume=resume,
            device=device,
            progress=lambda done, total, _: bars("policy steps", done, total),
        )
    _report(summary, json_output, f"trained {summary.policy}")
