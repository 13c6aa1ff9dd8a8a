"""Size on disk and read speed of the dataset for each chunk length and compression.

Examples:
    .venv/bin/python benchmarks/dataset_chunking.py
    .venv/bin/python benchmarks/dataset_chunking.py --json
    .venv/bin/python benchmarks/dataset_chunking.py --frames 1000 --windows 100

A synthetic dataset shaped like ours (T frames of point_cloud (1024, 6), hand_object_cloud (1024, 3),
force_image (22, 30, 3), state (22,), action (22,), all float32) is written in the zarr v2 format with
each chunk_frames in {1, 10, 100, 1000} and each of no compression, Blosc lz4 and Blosc zstd level 3
(byte shuffle), exactly as formats/dataset_zarr.py writes its arrays. For each it measures:

- size on disk (bytes of every file) and the number of files (an append hard-links one per chunk);
- load: CPU seconds to read every array whole, what DP3 / diffusion_policy's ReplayBuffer does at start;
- windows/s: training windows of 3 observation + 8 prediction frames at random starts, all keys,
  read lazily from disk (a loader that does not hold the dataset in memory), per CPU second.
Write time is wall time.

Ratios are against DP3's setting, chunk_frames 100 with Blosc zstd 3, measured in this run.

The data are synthetic, so compression ratios are indicative: clouds are fresh samples of a fixed
scene each frame (FPS output has no per-index temporal order) with 1 mm depth quantisation and
8-bit colour; forces are 0.01 N steps and zero away from contact; state and action are smooth.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

from formats.dataset_zarr import Compression
from transdex.keys import ACTION, FORCE_IMAGE, GLOBAL_CLOUD_ZARR, HAND_OBJECT_CLOUD, STATE

CHUNK_FRAMES = (1, 10, 100, 1000)
COMPRESSIONS: dict[str, Compression | None] = {
    "none": None,
    "lz4": Compression(cname="lz4", clevel=5),
    "zstd3": Compression(cname="zstd", clevel=3),
}
BASELINE = (100, "zstd3")  # DP3's chunks and compressor
OBS_FRAMES, PRED_FRAMES = 3, 8  # a training window: 3 observed frames, then 8 predicted


def synthetic_dataset(num_frames: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Arrays (T, ...) float32 with the structure described in the module docstring."""
    scene = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 0.3], size=(20_000, 3))
    colour = rng.integers(0, 256, size=(20_000, 3)) / 255.0
    pick = rng.integers(0, len(scene), size=(num_frames, 1024))
    xyz = np.round((scene[pick] + rng.normal(0.0, 0.002, size=(num_frames, 1024, 3))) * 1000) / 1000
    cloud = np.concatenate([xyz, colour[pick]], axis=-1).astype(np.float32)

    centre = np.cumsum(rng.normal(0.0, 0.002, size=(num_frames, 1, 3)), axis=0)
    hand = np.round((centre + rng.normal(0.0, 0.05, size=(num_frames, 1024, 3))) * 1000) / 1000

    contact = (np.sin(np.arange(num_frames) / 40.0) > 0.3)[:, None, None, None]
    active = rng.random(size=(1, 22, 30, 1)) < 0.15
    force = (
        np.round(np.abs(rng.normal(0.0, 2.0, size=(num_frames, 22, 30, 3))) * 100) / 100 * contact * active
    )

    state = np.cumsum(rng.normal(0.0, 0.01, size=(num_frames, 22)), axis=0)
    action = state + rng.normal(0.0, 0.001, size=state.shape)
    arrays = {
        GLOBAL_CLOUD_ZARR: cloud,
        HAND_OBJECT_CLOUD: hand,
        FORCE_IMAGE: force,
        STATE: state,
        ACTION: action,
    }
    return {key: value.astype(np.float32) for key, value in arrays.items()}


def folder_size(path: Path) -> tuple[int, int]:
    """(bytes, files) of every file under ``path``."""
    sizes = [entry.stat().st_size for entry in path.rglob("*") if entry.is_file()]
    return sum(sizes), len(sizes)


def measure(
    arrays: dict[str, np.ndarray],
    path: Path,
    chunk_frames: int,
    compression: Compression | None,
    num_windows: int,
    max_seconds: float,
    rng: np.random.Generator,
) -> dict[str, float]:
    """Write ``arrays`` with this layout, then time a whole load and random training windows."""
    started = time.perf_counter()
    data = zarr.open_group(path, mode="w", zarr_format=2).create_group("data")
    codec = None if compression is None else compression.codec(2)
    for key, value in arrays.items():
        array = data.create_array(
            key,
            shape=value.shape,
            chunks=(chunk_frames, *value.shape[1:]),
            dtype=value.dtype,
            compressors=codec,
            fill_value=0,
        )
        array[:] = value
    write_s = time.perf_counter() - started
    size, files = folder_size(path)

    # Reads are timed in CPU seconds of this process (all threads): the files sit in the page cache,
    # and CPU time does not grow when other jobs share the machine, as wall time does.
    stored = {key: zarr.open_array(path / "data" / key, mode="r") for key in arrays}
    started = time.process_time()
    for array in stored.values():
        array[:]
    load_s = time.process_time() - started

    window = OBS_FRAMES + PRED_FRAMES
    starts = rng.integers(0, len(arrays[STATE]) - window, size=num_windows)
    started, started_wall, done = time.process_time(), time.perf_counter(), 0
    for start in starts:
        for array in stored.values():
            array[start : start + window]
        done += 1
        if time.perf_counter() - started_wall > max_seconds:
            break
    windows_per_s = done / (time.process_time() - started)
    shutil.rmtree(path)
    return {
        "bytes": size,
        "files": files,
        "write_s": write_s,
        "load_s": load_s,
        "windows_per_s": windows_per_s,
    }


def run(num_frames: int, num_windows: int, max_seconds: float, seed: int, workdir: Path) -> dict[str, object]:
    """Every layout's measurements plus ratios to ``BASELINE``, as one JSON-ready object."""
    rng = np.random.default_rng(seed)
    arrays = synthetic_dataset(num_frames, rng)
    rows = []
    for chunk_frames in CHUNK_FRAMES:
        for name, compression in COMPRESSIONS.items():
            numbers = measure(
                arrays,
                workdir / f"c{chunk_frames}_{name}.zarr",
                chunk_frames,
                compression,
                num_windows,
                max_seconds,
                np.random.default_rng(seed + 1),
            )
            rows.append({"chunk_frames": chunk_frames, "compression": name, **numbers})
    base = next(r for r in rows if (r["chunk_frames"], r["compression"]) == BASELINE)
    for row in rows:
        row["size_ratio"] = row["bytes"] / base["bytes"]
        row["load_ratio"] = row["load_s"] / base["load_s"]
        row["windows_ratio"] = row["windows_per_s"] / base["windows_per_s"]
    raw = sum(value.nbytes for value in arrays.values())
    baseline = {"chunk_frames": BASELINE[0], "compression": BASELINE[1]}
    return {
        "frames": num_frames,
        "raw_bytes": raw,
        "baseline": baseline,
        "cpu_count": os.cpu_count(),
        "rows": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000, help="frames T of the synthetic dataset")
    parser.add_argument("--windows", type=int, default=200, help="random windows read per layout")
    parser.add_argument("--max-seconds", type=float, default=1.0, help="cap on the window reads per layout")
    parser.add_argument("--seed", type=int, default=0, help="seed of the data and of the window starts")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="dataset_chunking_") as workdir:
        report = run(args.frames, args.windows, args.max_seconds, args.seed, Path(workdir))
    if args.json:
        print(json.dumps(report))
        return
    print(
        f"T = {report['frames']} frames, {report['raw_bytes'] / 2**20:.0f} MiB raw; "
        f"ratios against chunk 100 + zstd3 (DP3), measured in this run"
    )
    print(
        f"{'chunk':>6} {'codec':>6} {'MiB':>8} {'files':>7} {'size':>6} {'write s':>8} {'load cpu s':>10} {'load':>6}"
        f" {'win/cpu s':>10} {'win':>6}"
    )
    for r in report["rows"]:
        print(
            f"{r['chunk_frames']:>6} {r['compression']:>6} {r['bytes'] / 2**20:>8.1f} {r['files']:>7} "
            f"{r['size_ratio']:>5.2f}x {r['write_s']:>8.2f} {r['load_s']:>10.2f} {r['load_ratio']:>5.2f}x "
            f"{r['windows_per_s']:>10.0f} {r['windows_ratio']:>5.2f}x"
        )


if __name__ == "__main__":
    main()
