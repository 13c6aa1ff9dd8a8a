"""Fixtures of the Rerun view tests; the factories behind them are in viz_factories.py."""

from __future__ import annotations

from pathlib import Path

import pytest
import rerun as rr
from viz_factories import write_dataset, write_session


@pytest.fixture(autouse=True)
def strict_rerun():
    """Make Rerun raise on data it cannot log instead of warning, so a bad call fails its test."""
    previous = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(previous)


@pytest.fixture
def session_dir(tmp_path: Path) -> Path:
    return write_session(tmp_path / "session")


@pytest.fixture
def dataset_path(tmp_path: Path) -> Path:
    return write_dataset(tmp_path / "pour.zarr")
