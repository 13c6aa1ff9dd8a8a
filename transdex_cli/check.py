"""`transdex check`: audit a session or a dataset (extrinsics, clocks, tactile vs vision, what the policy sees)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from transdex_cli.common import Json, print_json, progress_bars, reported_errors, stdout, usage_error


def check(
    path: Annotated[Path, typer.Argument(exists=True, help="A session folder or a dataset .zarr.")],
    config: Annotated[
        Path | None, typer.Option(exists=True, dir_okay=False, help="Thresholds (JSON of CheckConfig).")
    ] = None,
    overrides: Annotated[
        list[str] | None, typer.Option("--set", help="Override one threshold, e.g. --set lag_ms=20.")
    ] = None,
    markdown: Annotated[
        Path | None, typer.Option(dir_okay=False, help="Also write the report as Markdown here.")
    ] = None,
    rrd: Annotated[
        Path | None, typer.Option(dir_okay=False, help="Write a Rerun view of the worst frames (sessions).")
    ] = None,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 3 when anything is flagged.")] = False,
    json_output: Json = False,
) -> None:
    """Check PATH: camera extrinsics against the FK hand, device clock offsets, tactile contacts against
    what the cameras see, valid depth and crops, and stream gaps; print a report per episode.

    Examples:

        transdex check samples/sessions/pour-seed0

        transdex check out/session --set lag_ms=20 --markdown report.md --rrd worst.rrd --strict

        transdex check out/data.zarr --json
    """
    from formats.atomic import write_text_atomic
    from formats.session import is_session_dir
    from transdex.check.config import CheckConfig
    from transdex.check.run import check_path
    from transdex.config import apply_overrides, load_config

    if rrd is not None and not is_session_dir(path):
        raise usage_error("--rrd", "the view of the worst frames needs a session folder")
    with reported_errors(), progress_bars(enabled=not json_output) as progress:
        settings = load_config(CheckConfig, config) if config is not None else CheckConfig()
        settings = apply_overrides(settings, overrides or [])

        def update(stage: str, done: int, total: int) -> None:
            progress(f"check {path.name}", done, total)

        report, frames = check_path(path, settings, update)
        if rrd is not None and frames is not None:
            from transdex.viz.check_view import write_check_view

            write_check_view(report, frames, rrd)
        if markdown is not None:
            write_text_atomic(markdown, report.to_markdown())
    if json_output:
        print_json(report.to_dict())
    else:
        stdout.print(report.to_markdown(), markup=False)
        stdout.print(
            f"checked {len(report.episodes)} episode(s), {report.recording_s:.1f} s of recording in "
            f"{report.wall_s:.1f} s: {report.flagged} flagged"
        )
    if strict and report.flagged:
        raise typer.Exit(code=3)
