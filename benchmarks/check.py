"""`transdex check` speed: seconds of checking per minute of recording, against `transdex inspect`.

Examples:
    .venv/bin/python benchmarks/check.py
    .venv/bin/python benchmarks/check.py --frames 48 --json

Inputs: the shipped samples (samples/sessions/*, two 640x480 cameras at 5 Hz). Per session, measured in
the same run: the baseline, `transdex inspect` (every stream read and validated, one depth image
decoded), and the check (the session aligned, --frames frames sampled and every check run on them). Both
read the same files, so the ratio is what the geometry and timing checks add to reading them. The
table also says whether the sample passed clean, as docs/check.md requires of the shipped samples.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from transdex.check.config import CheckConfig
from transdex.check.run import check_path
from transdex.inspection import inspect_session

ROOT = Path(__file__).resolve().parents[1]


def measure(session: Path, config: CheckConfig) -> dict:
    started = time.perf_counter()
    inspect_session(session)
    inspect_s = time.perf_counter() - started
    report, _ = check_path(session, config)
    minutes = report.recording_s / 60
    return {
        "recording_s": report.recording_s,
        "inspect_s": inspect_s,
        "check_s": report.wall_s,
        "check_s_per_min": report.wall_s / minutes,
        "inspect_s_per_min": inspect_s / minutes,
        "ratio_vs_inspect": report.wall_s / inspect_s,
        "flagged": report.flagged,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=CheckConfig().frames, help="frames sampled per session")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    config = CheckConfig(frames=args.frames)
    sessions = sorted(p for p in (ROOT / "samples" / "sessions").iterdir() if (p / "session.json").exists())
    rows = {session.name: measure(session, config) for session in sessions}
    total_minutes = sum(r["recording_s"] for r in rows.values()) / 60
    result = {
        "rows": rows,
        "frames": args.frames,
        "check_s_per_min": sum(r["check_s"] for r in rows.values()) / total_minutes,
        "inspect_s_per_min": sum(r["inspect_s"] for r in rows.values()) / total_minutes,
    }
    result["ratio_vs_inspect"] = result["check_s_per_min"] / result["inspect_s_per_min"]
    if args.json:
        print(json.dumps(result, sort_keys=True))
        return
    print(
        f"{'session':<16}{'rec s':>7}{'inspect s':>11}{'check s':>9}{'check s/min':>13}{'x inspect':>11}{'flagged':>9}"
    )
    for name, r in rows.items():
        print(
            f"{name:<16}{r['recording_s']:>7.1f}{r['inspect_s']:>11.2f}{r['check_s']:>9.2f}"
            f"{r['check_s_per_min']:>13.1f}{r['ratio_vs_inspect']:>11.1f}{r['flagged']:>9}"
        )
    print(
        f"all: {result['check_s_per_min']:.1f} s of checking per minute of recording "
        f"({result['ratio_vs_inspect']:.1f}x inspect's {result['inspect_s_per_min']:.1f} s), {args.frames} frames sampled"
    )


if __name__ == "__main__":
    main()
