"""Conversion speed and memory: frames/s, real-time factor and peak memory of `transdex convert`.

Examples:
    .venv/bin/python benchmarks/convert.py
    .venv/bin/python benchmarks/convert.py --seconds 20 --json

Inputs: the shipped samples (samples/sessions/*) and a longer simulated session recorded with the
default rig: two 640x480 cameras at 30 Hz (cached under --work, recorded on first use with
`transdex sim record`). Each conversion runs in a fresh process so its peak memory (max RSS) is its own.

Runs, per input:
- ours: the default pipeline (bucket FPS, ICP every 10 frames) with --workers 2;
- baseline: the straightforward version measured in the same run: open3d FPS and ICP on every
  frame, one process.
Memory against length: ours on the long session and on one half its length; the ratio of peak
memories shows whether memory grows with the session. Goal (issue #4): >= 3x real time for two
640x480 cameras at 30 Hz on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.convert import convert_sessions
sessions, out, workers, baseline = json.loads(sys.argv[1])
config = ConvertConfig(icp_every=1, fps_backend="open3d") if baseline else ConvertConfig()
started = time.perf_counter()
summary = convert_sessions([Path(s) for s in sessions], Path(out) / "data.zarr", Path(out) / "mcap", config, workers=workers)
wall = time.perf_counter() - started
result = summary.to_dict()
peak = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
print(json.dumps({"wall_s": wall, "frames": result["frames"], "recording_s": result["recording_s"],
                  "failed": result["failed"], "peak_rss_mb": peak / 1024}))
"""


def convert(sessions: list[Path], workers: int, baseline: bool) -> dict:
    """One conversion in a fresh process; returns its figures."""
    with tempfile.TemporaryDirectory(prefix="transdex-bench-") as out:
        args = json.dumps([[str(s) for s in sessions], out, workers, baseline])
        done = subprocess.run(
            [sys.executable, "-c", CHILD, args], capture_output=True, text=True, check=True, cwd=ROOT
        )
        figures = json.loads(done.stdout.strip().splitlines()[-1])
    figures["frames_per_s"] = figures["frames"] / figures["wall_s"]
    figures["realtime_factor"] = figures["recording_s"] / figures["wall_s"]
    return figures


def long_session(work: Path, task: str, seconds: float) -> Path:
    """A default-rig session (2 x 640x480 at 30 Hz) of ``seconds``, recorded once and cached."""
    from transdex.sim.recorder import RecordConfig, record_session

    path = work / f"long-{task}-{seconds:g}s"
    if not (path / "session.json").exists():
        record_session(task, path, 0, RecordConfig(seconds=seconds))
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=12.0, help="length of the long session (sim s)")
    parser.add_argument("--task", default="pour")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "transdex-bench-convert")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)

    inputs = {
        "samples": sorted(
            p for p in (ROOT / "samples" / "sessions").iterdir() if (p / "session.json").exists()
        )
    }
    inputs["long"] = [long_session(args.work, args.task, args.seconds)]
    inputs["long-half"] = [long_session(args.work, args.task, args.seconds / 2)]
    rows = {}
    for name in ("samples", "long"):
        rows[f"{name}/ours"] = convert(inputs[name], workers=2, baseline=False)
        rows[f"{name}/baseline"] = convert(inputs[name], workers=1, baseline=True)
    rows["long-half/ours"] = convert(inputs["long-half"], workers=2, baseline=False)
    ratios = {
        name: rows[f"{name}/ours"]["frames_per_s"] / rows[f"{name}/baseline"]["frames_per_s"]
        for name in ("samples", "long")
    }
    memory_growth = rows["long/ours"]["peak_rss_mb"] / rows["long-half/ours"]["peak_rss_mb"]
    result = {
        "rows": rows,
        "speedup_vs_baseline": ratios,
        "peak_memory_long_over_half": memory_growth,
        "long_session_s": args.seconds,
        "cameras": "2 x 640x480 @ 30 Hz (long); samples: 2 x 424x240 @ 6 Hz",
    }
    if args.json:
        print(json.dumps(result, sort_keys=True))
        return
    print(f"{'run':<22}{'frames':>8}{'wall s':>9}{'frames/s':>10}{'x real time':>13}{'peak MB':>10}")
    for name, r in rows.items():
        print(
            f"{name:<22}{r['frames']:>8}{r['wall_s']:>9.2f}{r['frames_per_s']:>10.1f}{r['realtime_factor']:>13.2f}{r['peak_rss_mb']:>10.0f}"
        )
    for name, ratio in ratios.items():
        print(f"speed-up of ours over the baseline on {name}: {ratio:.2f}x")
    print(f"peak memory, long session over half-length session: {memory_growth:.2f}x")


if __name__ == "__main__":
    main()
