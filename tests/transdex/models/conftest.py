"""Policy tests run on one thread."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _one_thread(one_thread: None) -> None:
    """Every test of the models on one thread (tests/conftest.py's ``one_thread``)."""
