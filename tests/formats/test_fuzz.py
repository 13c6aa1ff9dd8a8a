"""Property-based fuzzing of every file type a session, a dataset, a corpus and a checkpoint hold: each
damaged copy is rejected in one line or read with a warning, and no command leaves a partial output.

The example counts keep the suite fast; ``benchmarks/fuzz.py`` runs the same property much longer.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import pytest
from factories import write_toy_corpus
from fuzz_harness import Damage, build_ros2_sessions, check, damages, targets
from hypothesis import HealthCheck, given, settings

EXAMPLES = {"pre-training checkpoint (torch zip)": 4}  # each accepted checkpoint runs an evaluation
DEFAULT_EXAMPLES = 5  # the suite stays under 10 minutes; benchmarks/fuzz.py --examples N runs longer


@pytest.fixture(scope="module")
def fixtures(
    tmp_path_factory: pytest.TempPathFactory, hold_session: Path, hold_dataset: Path, small_rig: Path
) -> Path:
    """Undamaged originals: a session, its rosbag2 variants, a dataset, a corpus and a pre-training run, as
    the targets name them."""
    from factories import tiny_pretrain_config

    from transdex.training.pretrain import train_pretrain

    root = tmp_path_factory.mktemp("fuzz")
    shutil.copytree(hold_session, root / "session")
    build_ros2_sessions(root, small_rig)
    shutil.copytree(hold_dataset, root / "dataset.zarr")
    write_toy_corpus(root / "corpus.zarr")
    train_pretrain(tiny_pretrain_config(total_steps=1), root / "corpus.zarr", root / "run")
    return root


@pytest.mark.parametrize("target", targets(Path("corpus.zarr")), ids=lambda t: t.name)
def test_damaged_file_is_rejected_in_one_line_or_read(fixtures: Path, target):
    target = next(t for t in targets(fixtures / "corpus.zarr") if t.name == target.name)

    @settings(
        max_examples=EXAMPLES.get(target.name, DEFAULT_EXAMPLES),
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(damage=damages)
    def damaged(damage: Damage) -> None:
        with tempfile.TemporaryDirectory() as work:
            check(target, fixtures, damage, Path(work))

    damaged()
