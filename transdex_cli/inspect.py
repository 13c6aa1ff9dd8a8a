"""`transdex inspect`: validate a session, MCAP file or rig and print a summary."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from transdex_cli.common import Json, print_json, reported_errors, stdout


def inspect(
    path: Annotated[
        Path,
        typer.Argument(
            exists=True, help="A session folder, a dataset or corpus .zarr, an .mcap file or a rig .yaml."
        ),
    ],
    json_output: Json = False,
) -> None:
    """Validate PATH and print a summary: per stream for a session (rate, duration, gaps, ranges).

    Examples:

        transdex inspect samples/sessions/pour-seed0

        transdex inspect out/samples.zarr --json
    """
    from transdex.inspection import inspect_path

    with reported_errors():
        report = inspect_path(path)
    if json_output:
        print_json(report.to_dict())
        return
    stdout.print(f"[bold]{report.kind}[/bold] {report.path}: valid")
    for key, value in report.facts.items():
        stdout.print(f"  {key}: {value}")
    if not report.streams:
        return
    streams = Table("stream", "kind", "frames", "rate Hz (nominal)", "start s", "duration s", "gaps")
    ranges = Table("stream", "quantity", "min", "max")
    for s in report.streams:
        streams.add_row(
            s.name,
            s.kind,
            str(s.frames),
            f"{s.rate_hz:.1f} ({s.nominal_rate_hz:g})",
            f"{s.start_s:.3f}",
            f"{s.duration_s:.2f}",
            str(len(s.gaps)),
        )
        for quantity, (lo, hi) in s.ranges.items():
            ranges.add_row(s.name, quantity, f"{lo:.4g}", f"{hi:.4g}")
    stdout.print(streams)
    stdout.print(ranges)
    for s in report.streams:
        for warning in s.warnings:
            stdout.print(f"warning: {s.name}: {warning}")
