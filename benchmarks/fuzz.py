"""A longer run of the fuzz property of tests/formats/test_fuzz.py: damaged copies of every file type.

Examples:
    .venv/bin/python benchmarks/fuzz.py
    .venv/bin/python benchmarks/fuzz.py --examples 500 --seed 7 --json

For each file type it draws ``--examples`` random damages (tests/fuzz_harness.py: truncation, flipped or
zeroed bytes, non-UTF-8 text, NUL bytes, huge numbers, an empty file, a folder) and checks the property:
one clean line and no partial output, or success. The ratio column is the mean time of a damaged run
over the undamaged command's (the baseline, measured in the same run). Exit code 1 if any example broke it.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT)]
sys.path.append(
    str(ROOT / "tests")
)  # the harness and factories; after the package so tests/transdex shadows nothing

from factories import record_hold_session, write_small_rig, write_toy_corpus  # noqa: E402
from fuzz_harness import DAMAGE_KINDS, Damage, build_ros2_sessions, check, targets  # noqa: E402


def build_fixtures(root: Path) -> Path:
    """The undamaged originals the targets name: a session, its rosbag2 variants, a dataset, a corpus and a
    pre-training run."""
    from factories import tiny_pretrain_config

    from transdex.pipeline.config import ConvertConfig
    from transdex.pipeline.convert import convert_sessions
    from transdex.training.pretrain import train_pretrain

    root.mkdir(parents=True)
    rig = write_small_rig(root / "rig.yaml")
    record_hold_session(root / "session", rig)
    build_ros2_sessions(root, rig)
    convert_sessions([root / "session"], root / "dataset.zarr", None, ConvertConfig())
    write_toy_corpus(root / "corpus.zarr")
    train_pretrain(tiny_pretrain_config(total_steps=1), root / "corpus.zarr", root / "run")
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=200, help="damaged copies per file type")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    rows, broken = {}, []
    with tempfile.TemporaryDirectory(prefix="transdex-bench-fuzz-") as work:
        fixtures = build_fixtures(Path(work) / "fixtures")
        for i, target in enumerate(targets(fixtures / "corpus.zarr")):
            started = time.perf_counter()
            check(
                target, fixtures, Damage("zero", 0.0, 0), Path(work) / f"baseline-{i}"
            )  # zero bytes: undamaged
            baseline_s = time.perf_counter() - started
            counts = {"rejected": 0, "accepted": 0, "broken": 0}
            started = time.perf_counter()
            for k in range(args.examples):
                damage = Damage(rng.choice(DAMAGE_KINDS), rng.random(), rng.randint(1, 64))
                try:
                    counts[check(target, fixtures, damage, Path(work) / f"{i}-{k}")] += 1
                except AssertionError as error:
                    counts["broken"] += 1
                    broken.append(
                        {
                            "file": target.name,
                            "damage": repr(damage),
                            "error": "".join(traceback.format_exception_only(error)).strip()[-500:],
                        }
                    )
            mean_s = (time.perf_counter() - started) / max(args.examples, 1)
            rows[target.name] = {
                **counts,
                "examples": args.examples,
                "mean_s": mean_s,
                "baseline_s": baseline_s,
                "ratio": mean_s / baseline_s,
            }
    if args.json:
        print(json.dumps({"seed": args.seed, "file_types": rows, "broken": broken}, sort_keys=True))
    else:
        print(
            f"{'file type':40} {'examples':>8} {'rejected':>8} {'accepted':>8} {'broken':>6} {'mean s':>7} {'ratio':>6}"
        )
        for name, row in rows.items():
            print(
                f"{name:40} {row['examples']:8d} {row['rejected']:8d} {row['accepted']:8d} {row['broken']:6d} "
                f"{row['mean_s']:7.3f} {row['ratio']:6.2f}"
            )
        for case in broken:
            print(f"BROKEN {case['file']} {case['damage']}: {case['error']}")
    sys.exit(1 if broken else 0)


if __name__ == "__main__":
    main()
