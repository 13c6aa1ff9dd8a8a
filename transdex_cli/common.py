"""What every command shares: the stderr console, error reporting, JSON output, progress bars."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sys
from collections.abc import Callable, Iterator
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from formats.errors import TransDexError

# soft_wrap: a message stays one line at any terminal width (a wrapped error would read as two).
stderr = Console(stderr=True, soft_wrap=True)
stdout = Console(highlight=False, soft_wrap=True)


def fail(error: TransDexError) -> NoReturn:
    """Print a TransDexError as its one line on stderr and exit 1."""
    stderr.print(f"[red]error:[/red] {error}", markup=True, highlight=False)
    raise typer.Exit(code=1)


@contextlib.contextmanager
def reported_errors() -> Iterator[None]:
    """Turn a TransDexError inside the block into its one line and exit code 1; anything else is a bug."""
    try:
        yield
    except TransDexError as error:
        fail(error)


def print_json(result: Any) -> None:
    """Write exactly one RFC 8259 JSON object to stdout: an undefined number (NaN, inf) is ``null``, and
    the report keeps its reason beside it (``num_empty`` for a reconstruction score, for example)."""
    sys.stdout.write(json.dumps(_defined(result), sort_keys=True, default=str, allow_nan=False) + "\n")


def _defined(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _defined(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_defined(item) for item in value]
    return value


Json = Annotated[bool, typer.Option("--json", help="Print one JSON object with the result.")]


def setup_logging(verbose: bool) -> None:
    """Configure logging once, at the entry point: INFO per stage with --verbose, warnings otherwise."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
        force=True,  # a second run in one process (tests) logs to that run's stderr, not a closed one
    )


@contextlib.contextmanager
def progress_bars(enabled: bool) -> Iterator[Callable[[str, float, float], None]]:
    """Yield ``update(name, done, total)``: one rich bar per name on stderr, added when first seen.

    Silent with ``enabled`` False (``--json``) or when stderr is not a terminal.
    """
    if not enabled or not stderr.is_terminal:
        yield lambda name, done, total: None
        return
    columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn()]
    with Progress(*columns, console=stderr, transient=False) as progress:
        tasks: dict[str, int] = {}

        def update(name: str, done: float, total: float) -> None:
            if name not in tasks:
                tasks[name] = progress.add_task(name, total=total)
            progress.update(tasks[name], completed=done, total=total)

        yield update
