"""`transdex inspect`: validate a session, MCAP file or rig and print a summary."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from transdex_cli.common import print_json, reported_errors, stdout


def inspect(
    path: Annotated[Path, typer.Argument(exists=True, help="A session folder, an .mcap file or a rig .yaml.")],
    json_output: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of tables.")] = False,
) -> None:
    """Validate PATH and print a per-stream summary (rate, duration, gaps, ranges).

    Examples:

        transdex inspect samples/sessions/pour-seed0

        transdex inspect samples/sessions/pour-seed0 --json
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
    table = Table("stream", "kind", "frames", "rate Hz (nominal)", "duration s", "gaps", "ranges")
    for s in report.streams:
        ranges = "; ".join(f"{k} [{lo:.4g}, {hi:.4g}]" for k, (lo, hi) in s.ranges.items())
        table.add_row(
            s.name, s.kind, str(s.frames), f"{s.rate_hz:.1f} ({s.nominal_rate_hz:g})", f"{s.duration_s:.2f}", str(len(s.gaps)), ranges
        )
    stdout.print(table)
