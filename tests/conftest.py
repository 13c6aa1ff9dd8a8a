"""Session-scoped fixtures shared across the suite: tiny real rigs, sessions and datasets."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
from factories import record_hold_session, write_small_rig

if os.environ.get("PYTEST_XDIST_WORKER"):
    # The suite runs as two xdist workers on two cores: two torch threads per worker oversubscribe them and
    # stall. One thread per worker, inherited by the CLI subprocesses the tests start.
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def small_rig(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_small_rig(tmp_path_factory.mktemp("rig") / "rig.yaml")


@pytest.fixture(scope="session")
def hold_session(tmp_path_factory: pytest.TempPathFactory, small_rig: Path) -> Path:
    """One recorded session, shared read-only by the tests of the suite."""
    return record_hold_session(tmp_path_factory.mktemp("sessions") / "hold-seed0", small_rig)


@pytest.fixture(scope="session")
def hold_dataset(tmp_path_factory: pytest.TempPathFactory, small_rig: Path) -> Path:
    """A converted dataset of two recorded hold sessions (two episodes), shared read-only."""
    from transdex.pipeline.config import ConvertConfig
    from transdex.pipeline.convert import convert_sessions

    root = tmp_path_factory.mktemp("dataset")
    sessions = [
        record_hold_session(root / f"hold-seed{seed}", small_rig, seed=seed, seconds=1.5) for seed in (0, 1)
    ]
    convert_sessions(sessions, root / "hold.zarr", None, ConvertConfig())
    return root / "hold.zarr"


@pytest.fixture
def one_thread() -> Iterator[None]:
    """One torch thread for the test: on the shared 2-core machines two contending threads run slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
