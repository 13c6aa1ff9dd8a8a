"""What every command shares: the stderr console, error reporting, the registries' choices, JSON output,
progress bars.

Errors follow one convention. A wrong command line (a value not among the choices, a missing or conflicting
option, a path that does not exist) is a usage error, exit 2: Typer reports its own checks, and a command's own
check raises ``usage_error`` so that it reads the same, naming the option. A wrong input (a file's content, a
config value from a file, a preset or ``--set``) is a ``TransDexError``, exit 1, printed as its one line naming
the file or field.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sys
from collections.abc import Callable, Iterable, Iterator
from enum import StrEnum
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from formats.corpus_zarr import SPLIT_SELECTIONS
from formats.errors import TransDexError
from transdex.keys import TASKS, UNKNOWN_TASK
from transdex.names import CLOSED_LOOP_SETTINGS, POLICIES, PRECISIONS
from transdex.training.sampler import EPISODE_SPLITS

# soft_wrap: a message stays one line at any terminal width (a wrapped error would read as two).
stderr = Console(stderr=True, soft_wrap=True)
stdout = Console(highlight=False, soft_wrap=True)


def _choices(name: str, values: Iterable[str]) -> type[StrEnum]:
    """A Typer choice of a registry's names: ``--help`` lists them and any other value is a usage error.
    A StrEnum, so that messages print the bare name; the library is given ``.value``."""
    return StrEnum(name, {value: value for value in values})


# Only registries that import no torch or pybullet: every command builds these choices at start-up.
Task = _choices("Task", TASKS)
DatasetTask = _choices("DatasetTask", (*TASKS, UNKNOWN_TASK))
CorpusSplit = _choices("CorpusSplit", SPLIT_SELECTIONS)
EpisodeSplit = _choices("EpisodeSplit", EPISODE_SPLITS)
PolicyName = _choices("PolicyName", POLICIES)
Setting = _choices("Setting", CLOSED_LOOP_SETTINGS)
Precision = _choices("Precision", PRECISIONS)


def usage_error(option: str, message: str) -> typer.BadParameter:
    """A command's own check of its command line, reported like Typer's (exit 2, naming ``option``)."""
    return typer.BadParameter(message, param_hint=option)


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
    columns = [
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    ]
    with Progress(*columns, console=stderr, transient=False) as progress:
        tasks: dict[str, int] = {}

        def update(name: str, done: float, total: float) -> None:
            if name not in tasks:
                tasks[name] = progress.add_task(name, total=total)
            progress.update(tasks[name], completed=done, total=total)

        yield update
