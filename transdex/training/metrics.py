"""A run's metrics and figures: ``metrics.jsonl`` (one JSON object per logged step) and its ``curves.png``,
and the figure-to-PNG helpers the evaluations' plots use too.

Figures are drawn on matplotlib's Agg canvas of their own (no display, no global backend, pyplot never
imported); matplotlib is imported only when a figure is made.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from formats.atomic import write_bytes_atomic, write_text_atomic
from formats.errors import FormatError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

METRICS_NAME = "metrics.jsonl"
PLOT_NAME = "curves.png"


def new_figure(width: float, height: float) -> Figure:
    """A figure of ``width`` x ``height`` inches on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height))
    FigureCanvasAgg(figure)
    return figure


def png_bytes(figure: Figure) -> bytes:
    """The figure as a PNG file's bytes (80 dpi)."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=80)
    return buffer.getvalue()


def append_metrics(path: Path, record: Mapping[str, Any]) -> None:
    """Add one logged step's record to ``metrics.jsonl``."""
    with path.open("a", encoding="utf-8") as handle:
        handle.write(json.dumps(record) + "\n")


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """The records of a ``metrics.jsonl`` file, in order."""
    path = Path(path)
    records = []
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            raise FormatError(
                path, f"line {number}", "not a JSON object", "one JSON object per line"
            ) from None
    return records


def truncate_metrics(path: Path, step: int) -> None:
    """Drop records after ``step`` (a run that died after its last checkpoint logged steps it will redo)."""
    if path.exists():
        kept = [r for r in read_metrics(path) if r["step"] <= step]
        write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in kept))


def plot_metrics(metrics_path: Path, plot_path: Path) -> None:
    """PNG of every logged scalar against the step."""
    if not metrics_path.exists():
        return
    records = read_metrics(metrics_path)
    if not records:
        return
    keys = [k for k in records[0] if k not in ("step", "samples_per_s")]
    losses = [k for k in keys if k.endswith("loss")]
    panels = ([losses] if losses else []) + [[k] for k in keys if k not in losses]
    columns = min(3, len(panels))
    rows = math.ceil(len(panels) / columns)
    figure = new_figure(4 * columns, 3 * rows)
    steps = [r["step"] for r in records]
    for i, panel in enumerate(panels):
        axis = figure.add_subplot(rows, columns, i + 1)
        for key in panel:
            axis.plot(steps, [r.get(key, float("nan")) for r in records], label=key)
        axis.set_xlabel("step")
        if panel is losses:
            axis.legend(fontsize="small")
            if all(r.get(k, 1.0) > 0 for r in records for k in panel):
                axis.set_yscale("log")
        else:
            axis.set_title(panel[0])
    figure.subplots_adjust(wspace=0.35, hspace=0.5)
    write_bytes_atomic(plot_path, png_bytes(figure))
