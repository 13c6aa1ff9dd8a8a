"""Checkpoints: weights + config dict + format version (+ optimizer, schedule, RNG, data order).

Written atomically (temporary file, then rename) and read with ``torch.load(weights_only=True)``:
everything inside is tensors, numbers, strings, lists and dicts, so no pickled code ever runs.
``kind`` names what the file holds (``pretrain_run``, ``reconstruction_encoder``, ...) so that a
loader given the wrong file says so in one line.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from formats.atomic import write_bytes_atomic
from formats.errors import FormatError

FORMAT_VERSION = 1
# (found, wanted) -> what to pass instead, for the mix-ups a user makes between a run's two files.
KIND_HINTS = {
    ("reconstruction_encoder", "pretrain_run"): "this is the exported encoder; pass the run's checkpoint.pt, "
    "which also holds the decoder",
}


@dataclass
class Checkpoint:
    """What a checkpoint file holds; optional parts are empty dicts for model-only files."""

    kind: str
    config: dict[str, Any]
    state_dict: dict[str, torch.Tensor]
    step: int = 0
    optimizer: dict[str, Any] = field(default_factory=dict)
    scheduler: dict[str, Any] = field(default_factory=dict)  # e.g. {"name": "cosine_warmup", "step": 3}
    rng: dict[str, Any] = field(default_factory=dict)  # seeds / generator states needed to continue
    data: dict[str, Any] = field(default_factory=dict)  # data-order state (seed, position)
    ema_state_dict: dict[str, torch.Tensor] = field(
        default_factory=dict
    )  # the weights' moving average, if kept
    format_version: int = FORMAT_VERSION


def save_checkpoint(path: str | Path, checkpoint: Checkpoint) -> None:
    """Serialise ``checkpoint`` to ``path`` through a temporary file and a rename."""
    buffer = io.BytesIO()
    torch.save(
        {
            "format_version": checkpoint.format_version,
            "kind": checkpoint.kind,
            "config": checkpoint.config,
            "state_dict": checkpoint.state_dict,
            "step": checkpoint.step,
            "optimizer": checkpoint.optimizer,
            "scheduler": checkpoint.scheduler,
            "rng": checkpoint.rng,
            "data": checkpoint.data,
            "ema_state_dict": checkpoint.ema_state_dict,
        },
        buffer,
    )
    write_bytes_atomic(path, buffer.getvalue())


def load_checkpoint(path: str | Path, kind: str, map_location: str | torch.device = "cpu") -> Checkpoint:
    """Read a checkpoint of the given ``kind``; a wrong file raises ``FormatError`` naming the fault."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, None, "no such checkpoint file")
    try:
        raw = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, ValueError, OSError, pickle.UnpicklingError) as error:
        # torch raises these for truncated files, non-zip files (OSError from its zip reader) and pickled
        # classes outside the allowlist.
        raise FormatError(
            path,
            None,
            f"not a TransDex checkpoint ({type(error).__name__} under weights_only=True)",
            "tensors, numbers, strings, lists and dicts only",
        ) from None
    if not isinstance(raw, dict) or "format_version" not in raw:
        raise FormatError(
            path, "format_version", "missing", f"a TransDex checkpoint version {FORMAT_VERSION}"
        )
    if raw["format_version"] != FORMAT_VERSION:
        raise FormatError(path, "format_version", f"{raw['format_version']}", f"{FORMAT_VERSION}")
    if raw.get("kind") != kind:
        hint = KIND_HINTS.get((raw.get("kind"), kind))
        raise FormatError(path, "kind", f"{raw.get('kind')!r}", repr(kind) + (f" ({hint})" if hint else ""))
    return Checkpoint(
        kind=raw["kind"],
        config=raw["config"],
        state_dict=raw["state_dict"],
        step=raw["step"],
        optimizer=raw["optimizer"],
        scheduler=raw["scheduler"],
        rng=raw["rng"],
        data=raw["data"],
        ema_state_dict=raw.get("ema_state_dict", {}),
        format_version=raw["format_version"],
    )
