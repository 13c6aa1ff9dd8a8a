"""Tests of transdex/checkpoint.py: weights-only loading and one-line errors for other files."""

from __future__ import annotations

import fractions

import pytest
import torch

from formats.errors import FormatError
from transdex.checkpoint import Checkpoint, load_checkpoint, save_checkpoint


def test_checkpoint_loads_with_weights_only_and_rejects_other_files(tmp_path):
    path = tmp_path / "c.pt"
    save_checkpoint(
        path,
        Checkpoint(
            kind="k",
            config={"a": 1},
            state_dict={"w": torch.ones(2)},
            step=5,
            optimizer={"state": {}},
            rng={"seed": 3},
            data={"steps_done": 5},
        ),
    )
    loaded = load_checkpoint(path, kind="k")
    assert (
        loaded.step == 5 and torch.equal(loaded.state_dict["w"], torch.ones(2)) and loaded.format_version == 1
    )
    torch.save({"format_version": 99, "kind": "k"}, tmp_path / "v.pt")
    with pytest.raises(FormatError, match=r"^v\.pt: format_version: 99, expected 1$"):
        load_checkpoint(tmp_path / "v.pt", kind="k")
    torch.save(
        {"format_version": 1, "kind": "k", "bad": fractions.Fraction(1, 3)}, tmp_path / "p.pt"
    )  # pickled class
    with pytest.raises(FormatError, match=r"^p\.pt: not a TransDex checkpoint"):
        load_checkpoint(tmp_path / "p.pt", kind="k")
