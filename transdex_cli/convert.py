"""`transdex convert`: raw sessions -> a training dataset (zarr) and one MCAP per session."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import DatasetTask, Json, print_json, progress_bars, reported_errors, stderr, stdout


class Source(str, Enum):
    """How to read each folder given to convert."""

    auto = "auto"  # session.json -> session; meta.npz -> authors' episode
    session = "session"
    authors_layout = "authors-layout"


def convert(
    sessions: Annotated[
        list[Path],
        typer.Argument(
            exists=True,
            file_okay=False,
            help="Session folders (raw session format v1) or authors' epNNN/ folders.",
        ),
    ],
    zarr: Annotated[Path, typer.Option("--zarr", help="Dataset to write (zarr folder).")],
    mcap_dir: Annotated[
        Path | None, typer.Option("--mcap-dir", file_okay=False, help="Folder for one MCAP per session.")
    ] = None,
    fps: Annotated[float, typer.Option(help="Dataset clock rate (Hz).")] = 10.0,
    workers: Annotated[int, typer.Option(min=1, help="Processes computing clouds.")] = 1,
    append: Annotated[
        bool,
        typer.Option("--append", help="Add sessions to an existing dataset; ones already in it are skipped."),
    ] = False,
    zarr_format: Annotated[
        int, typer.Option("--zarr-format", min=2, max=3, help="zarr on-disk format (2: DP3 loaders).")
    ] = 2,
    json_output: Json = False,
    source: Annotated[
        Source,
        typer.Option(
            "--from",
            help="Folder layout: auto-detect, raw session, or the authors' "
            "processed episodes (docs/formats/authors-layout.md).",
        ),
    ] = Source.auto,
    task: Annotated[
        DatasetTask,
        typer.Option("--task", help="Task of the authors' episodes (their files do not name it)."),
    ] = DatasetTask("unknown"),
) -> None:
    """Convert recorded sessions into one training dataset and inspectable MCAP files.

    Examples:

        transdex convert samples/sessions/* --zarr out/samples.zarr --mcap-dir out/mcap

        transdex convert new_session/ --zarr out/samples.zarr --append --json

        transdex convert tests/formats/fixtures/authors_ep000 --zarr out/authors.zarr --task pour
    """
    from transdex.pipeline.config import ConvertConfig
    from transdex.pipeline.convert import convert_sessions

    with reported_errors():
        config = ConvertConfig(fps=fps)
        with progress_bars(enabled=not json_output) as progress:
            summary = convert_sessions(
                sessions,
                zarr,
                mcap_dir,
                config,
                workers=workers,
                append=append,
                zarr_format=zarr_format,
                progress=progress,
                source=source.value,
                task=task.value,
            )
    result = summary.to_dict()
    if json_output:
        print_json(result)
    else:
        for s in summary.sessions:
            if s.status == "failed":
                stderr.print(f"[red]failed[/red] {s.session}: {s.error}", highlight=False)
            else:
                stdout.print(
                    f"{s.status} {s.session}: {s.episodes} episode(s), {s.frames} frames, "
                    f"{len(s.gaps)} gap(s), {s.wall_s:.1f} s"
                )
        rt = result["realtime_factor"]
        stdout.print(
            f"{result['converted']} converted, {result['skipped']} skipped, {result['failed']} failed -> "
            f"{summary.dataset} ({result['frames']} frames, {result['wall_s']:.1f} s"
            + (f", {rt:.1f}x real time)" if rt else ")")
        )
    if summary.failed:
        raise typer.Exit(code=1)
