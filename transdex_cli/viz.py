"""`transdex viz`: Rerun views of raw sessions, converted episodes and reconstructions."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from transdex_cli.common import Json, print_json, reported_errors, stdout, usage_error

app = typer.Typer(
    help="Write Rerun views (.rrd) of sessions, episodes and reconstructions.", no_args_is_help=True
)

Out = Annotated[Path, typer.Option("--out", dir_okay=False, help="The .rrd file to write.")]
Spawn = Annotated[bool, typer.Option("--spawn", help="Open the native Rerun viewer on the file.")]
Serve = Annotated[bool, typer.Option("--serve", help="Host the Rerun web viewer on the file (port 9090).")]


def _report(path: Path, spawn: bool, serve: bool, json_output: bool, extra: dict | None = None) -> None:
    if json_output:
        print_json({"rrd": str(path), **(extra or {})})
    else:
        stdout.print(f"wrote {path}" + "".join(f", {k}: {v}" for k, v in (extra or {}).items()))
    if spawn or serve:
        from transdex.viz.recording import open_viewer

        open_viewer(path, serve=serve)


@app.command("session")
def session(
    session_dir: Annotated[Path, typer.Argument(exists=True, file_okay=False, help="A raw session folder.")],
    out: Out,
    spawn: Spawn = False,
    serve: Serve = False,
    json_output: Json = False,
) -> None:
    """The raw streams of a session (depth, color, mocap, glove, tactile, joints) before conversion.

    Examples:

        transdex viz session samples/sessions/pour-seed0 --out out/pour-session.rrd
    """
    from transdex.viz.session_view import write_session_view

    with reported_errors():
        path = write_session_view(session_dir, out)
    _report(path, spawn, serve, json_output)


@app.command("episode")
def episode(
    dataset: Annotated[
        Path, typer.Argument(exists=True, file_okay=False, help="A converted dataset (.zarr).")
    ],
    out: Out,
    episode_index: Annotated[int, typer.Option("--episode", min=0, help="Episode index.")] = 0,
    checkpoint: Annotated[
        Path | None,
        typer.Option(exists=True, dir_okay=False, help="A policy checkpoint: show its predicted chunks."),
    ] = None,
    spawn: Spawn = False,
    serve: Serve = False,
    json_output: Json = False,
) -> None:
    """One converted episode on a time line: clouds, tactile points, force image, robot, actions.

    Examples:

        transdex viz episode out/samples.zarr --episode 0 --out out/episode0.rrd
    """
    from transdex.viz.episode_view import write_episode_view

    with reported_errors():
        path = write_episode_view(dataset, episode_index, out, policy_checkpoint=checkpoint)
    _report(path, spawn, serve, json_output)


@app.command("recon")
def recon(
    checkpoint: Annotated[
        Path, typer.Option(exists=True, dir_okay=False, help="A pre-training checkpoint.pt.")
    ],
    out: Out,
    corpus: Annotated[
        Path | None, typer.Option(exists=True, file_okay=False, help="A corpus (.zarr) to draw samples from.")
    ] = None,
    index: Annotated[
        list[int] | None, typer.Option(help="Corpus sample indices (repeat the option).")
    ] = None,
    dataset: Annotated[
        Path | None,
        typer.Option(
            exists=True, file_okay=False, help="Instead: a converted dataset (real-world-like input)."
        ),
    ] = None,
    frame: Annotated[int, typer.Option(min=0, help="Dataset frame, with --dataset.")] = 0,
    mask_ratio: Annotated[
        float | None, typer.Option(min=0.0, max=0.95, help="Patch mask ratio; default the model's 0.7.")
    ] = None,
    spawn: Spawn = False,
    serve: Serve = False,
    json_output: Json = False,
) -> None:
    """What the pre-trained encoder reconstructs: visible and masked patches, confidence, ground truth.

    Examples:

        transdex viz recon --checkpoint runs/pre/checkpoint.pt --corpus out/corpus.zarr --index 0 --index 1 --out out/recon.rrd

        transdex viz recon --checkpoint runs/pre/checkpoint.pt --dataset out/samples.zarr --frame 5 --out out/recon-real.rrd
    """
    from transdex.viz.recon_view import write_recon_frame_view, write_recon_view

    if (corpus is None) == (dataset is None):
        raise usage_error(
            "--corpus", "give exactly one of --corpus (with --index) or --dataset (with --frame)"
        )
    with reported_errors():
        if corpus is not None:
            view = write_recon_view(checkpoint, corpus, index or [0], out, mask_ratio)
        else:
            view = write_recon_frame_view(checkpoint, dataset, frame, out, mask_ratio)
    scores = [dataclasses.asdict(score) for score in view.scores]
    if json_output:
        _report(view.path, spawn, serve, json_output, {"mask_ratio": view.mask_ratio, "samples": scores})
        return
    table = Table(
        "row", "category", "CD-L2", "F-score", "kept queries", title=f"mask ratio {view.mask_ratio:g}"
    )
    for score in view.scores:
        cd = "empty" if math.isnan(score.cd_l2) else f"{score.cd_l2:.4g}"  # no query above the threshold
        table.add_row(str(score.row), score.category, cd, f"{score.f_score:.3f}", str(score.num_kept))
    if view.scores:
        stdout.print(table)
    _report(view.path, spawn, serve, json_output)
