"""Latency of one action chunk through `transdex serve` (loopback) against in-process `Policy`, and a load run.

Examples:
    .venv/bin/python benchmarks/serve.py                                   # 300 requests per row, 60 s load
    .venv/bin/python benchmarks/serve.py --requests 50 --load-seconds 10 --json
    .venv/bin/python benchmarks/serve.py --precision int8                  # the int8 policy, both sides
    .venv/bin/python benchmarks/serve.py --precision compiled              # torch.compile'd fp32, both sides

The TransDex policy at ``--preset`` (weights from seed 0: latency does not depend on them) serves frames of the
default rig (two 640x480 D435s) and the default conversion. The frames are the simulated rig's first seconds
of a pour demonstration (the scripted expert driving, sensor models on), cycled. Every request asks for a chunk
(action_steps 1) and requests are paced at ``--rate`` Hz, as a control loop sends them.

Rows: ``observation`` sends the policy's own frame (pre-built observation mode); ``raw`` sends both cameras'
depth and colour, the joint positions and taxel forces, and the server builds the frame (raw-camera mode).
The baseline, measured in the same run, is the same work in-process: ``Policy.step`` on the frame, and for raw
the frame built first with the same code (``transdex.pipeline.live``). The baseline and the server each run in a
fresh process (``spawn``; the server as ``transdex serve`` does), one after the other, with the same torch threads.

The load run opens ``--load-clients`` sessions (threads of this process) sending frames (``--load-mode``, raw by
default) at ``--rate`` Hz for ``--load-seconds`` and reports failed calls, dropped frames (the server's count)
and the latency percentiles. Each client waits for its answer before its next frame, as a blocking control loop
does: a server that cannot keep up shows as latency, not as dropped frames (those need frames in flight at once).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from formats.rig import load_default_rig
from formats.stats import RunningStats, stats_to_dict
from transdex import keys
from transdex.client import CameraReading, RemotePolicy, ServerError
from transdex.inference import Policy, compile_model
from transdex.models.quantize import quantize_int8
from transdex.models.registry import build_policy, policy_config
from transdex.names import PRECISIONS
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.live import LiveObservations
from transdex.pipeline.observations import CameraFrame
from transdex.robot.assembly import RobotModel
from transdex.serving.server import PolicyServer, ServeConfig
from transdex.serving.session import ServedPolicy
from transdex.sim.experts.registry import make_expert
from transdex.sim.recorder import seed_streams
from transdex.sim.rollout import run
from transdex.sim.scene import RigScene
from transdex.sim.sensors import RigSensors, SensorConfig

Reading = tuple[list[CameraFrame], np.ndarray, np.ndarray]  # images, joint positions (23,), forces (660, 3)


class Recorder:
    """Drives the rig with the pour expert and keeps the raw readings of every frame at ``fps``."""

    def __init__(self, expert: Any, sensors: RigSensors, fps: float):
        self.expert, self.sensors, self.period = expert, sensors, 1.0 / fps
        self.live = LiveObservations(
            sensors.scene.rig, RobotModel.from_rig(sensors.scene.rig), ConvertConfig()
        )
        self.readings: list[Reading] = []

    def command(self, t_s: float, scene: RigScene) -> Any:
        if t_s + 1e-9 >= len(self.readings) * self.period:
            q = scene.joint_positions()
            link_poses, taxels = self.live.kinematics(q)
            forces = self.sensors.tactile_forces(link_poses, taxels)
            images = [CameraFrame(c.name, *self.sensors.camera_frame(c)) for c in scene.rig.cameras]
            self.readings.append((images, q, forces))
        return self.expert.command(t_s, scene)

    def observe(self, t_s: float, scene: RigScene) -> None:
        self.expert.observe(t_s, scene)


def record_readings(seconds: float, fps: float, seed: int = 0) -> list[Reading]:
    rig, expert, rngs = load_default_rig(), make_expert("pour"), seed_streams(seed)
    with RigScene(rig, expert.scene_config) as scene:
        expert.setup(scene, rngs["expert"])
        transparent = tuple(o.body for o in expert.objects if o.transparent)
        sensors = RigSensors(scene, transparent, SensorConfig(), rngs["tactile"], rngs["depth"])
        recorder = Recorder(expert, sensors, fps)
        run(scene, recorder, seconds)
    return recorder.readings


def observation_frames(readings: list[Reading], keys_read: tuple[str, ...]) -> list[dict[str, np.ndarray]]:
    rig = load_default_rig()
    live = LiveObservations(rig, RobotModel.from_rig(rig), ConvertConfig())
    frames = []
    for images, q, forces in readings:
        link_poses, taxels = live.kinematics(q)
        frame = live.frame(q, link_poses, taxels, forces, images)
        frames.append({key: frame[key] for key in keys_read})
    return frames


def frame_stats(frames: list[dict[str, np.ndarray]]) -> dict[str, dict[str, list[float]]]:
    """Normalisation statistics of the frames (the action's: the state's, the same pose + joints form)."""
    stats = {}
    for key, value in frames[0].items():
        if value.dtype != np.bool_:
            running = RunningStats(value.shape[-1])
            for frame in frames:
                running.update(frame[key].reshape(-1, value.shape[-1]))
            stats[key] = stats_to_dict(running)
    return stats | {keys.ACTION: stats[keys.STATE]}


def build_served(preset: str, stats: dict[str, Any], precision: str) -> ServedPolicy:
    """``precision``: fp32, int8, or compiled (fp32 through ``compile_model``, warmed up before timing)."""
    model = build_policy("transdex", policy_config("transdex", preset), torch.Generator().manual_seed(0))
    model.set_normalizer(stats)
    model = quantize_int8(model) if precision == "int8" else model.eval()
    model = compile_model(model) if precision == "compiled" else model
    served = ServedPolicy.of("transdex", model, load_default_rig(), ConvertConfig())
    if precision == "compiled":  # compile now, on a zero frame of the served shapes, not in a timed call
        frame = {key: np.zeros(shape, dtype) for key, (shape, dtype) in served.observation.items()}
        Policy(served.model).step(frame)
    return served


def serve_child(
    preset: str, stats: dict[str, Any], precision: str, threads: int, ready: Any, stop: Any
) -> None:
    """The server process: the same model (seed 0), port 0, until ``stop`` is set."""
    torch.set_num_threads(threads)
    server = PolicyServer(build_served(preset, stats, precision), ServeConfig(port=0, max_sessions=64))
    ready.put(server.start())
    stop.wait()
    ready.put(server.stop(grace_s=1))


WARMUP = 5  # calls before the timed ones: the first calls allocate, and fill the obs_T window


def baseline_child(
    preset: str,
    stats: dict[str, Any],
    precision: str,
    threads: int,
    frames: list[dict[str, np.ndarray]],
    readings: list[Reading],
    count: int,
    rate: float,
    results: Any,
) -> None:
    """In-process timings of both rows: ``Policy.step`` on the frames; the frames built from the readings
    (``transdex.pipeline.live``) and then ``Policy.step``."""
    torch.set_num_threads(threads)
    served = build_served(preset, stats, precision)
    policy = Policy(served.model, action_steps=1)
    observation = paced(count, rate, lambda i: policy.step(frames[i % len(frames)]))
    live, policy = (
        LiveObservations(served.rig, served.robot, served.convert),
        Policy(served.model, action_steps=1),
    )

    def raw(i: int) -> object:
        images, q, forces = readings[i % len(readings)]
        link_poses, taxels = live.kinematics(q)
        frame = live.frame(q, link_poses, taxels, forces, images)
        return policy.step({key: frame[key] for key in served.observation})

    results.put((observation, paced(count, rate, raw)))


def paced(count: int, rate: float, call: Callable[[int], object], seconds: float = math.inf) -> list[float]:
    """Milliseconds of each of ``count`` calls started every 1/rate s (a late call starts at once), after
    WARMUP untimed ones; none is started after ``seconds``."""
    times, start = [], time.perf_counter()
    for i in range(WARMUP + count):
        if time.perf_counter() - start > seconds:
            break
        delay = start + i / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        began = time.perf_counter()
        call(i)
        if i >= WARMUP:
            times.append((time.perf_counter() - began) * 1e3)
    return times


def percentiles(times: list[float]) -> dict[str, float]:
    if not times:  # a load run too short for its warm-up calls
        return {"p50_ms": math.nan, "p99_ms": math.nan}
    return {"p50_ms": float(np.percentile(times, 50)), "p99_ms": float(np.percentile(times, 99))}


def raw_step(remote: RemotePolicy, reading: Reading, depth_scale: dict[str, float]) -> object:
    images, q, forces = reading
    t = time.monotonic()
    cameras = {i.name: CameraReading(i.depth_mm, depth_scale[i.name], t, i.color) for i in images}
    return remote.step_raw(t, cameras, q, t, forces, t)


def measure(args: argparse.Namespace) -> dict[str, Any]:
    rig = load_default_rig()
    depth_scale = {c.name: c.depth_scale_m for c in rig.cameras}
    readings = record_readings(args.seconds, ConvertConfig().fps)
    frames = observation_frames(readings, policy_config("transdex", args.preset).observation_keys)
    stats = frame_stats(frames)
    n, rate, threads = args.requests, args.rate, torch.get_num_threads()
    context = multiprocessing.get_context("spawn")

    # The baseline in a fresh process too: this one ran open3d and pybullet, whose idle threads would
    # weigh on its torch timings and not on the server's.
    results = context.Queue()
    baseline = context.Process(
        target=baseline_child,
        args=(args.preset, stats, args.precision, threads, frames, readings, n, rate, results),
    )
    baseline.start()
    in_process = results.get()
    baseline.join()
    print(f"in-process: {[percentiles(t) for t in in_process]}", file=sys.stderr, flush=True)

    ready, stop = context.Queue(), context.Event()
    child = context.Process(
        target=serve_child, args=(args.preset, stats, args.precision, threads, ready, stop), daemon=True
    )
    child.start()
    address = f"127.0.0.1:{ready.get(timeout=300)}"
    try:
        with RemotePolicy(address, action_steps=1) as remote:
            through = paced(n, rate, lambda i: remote.step(frames[i % len(frames)]))
        rows = [row("observation", in_process[0], through)]
        print(f"observation: {rows[-1]}", file=sys.stderr, flush=True)  # progress: a row takes a minute
        with RemotePolicy(address, action_steps=1, raw=True) as remote:
            through = paced(n, rate, lambda i: raw_step(remote, readings[i % len(readings)], depth_scale))
        rows.append(row("raw", in_process[1], through))
        print(f"raw: {rows[-1]}", file=sys.stderr, flush=True)
        load = load_run(address, readings, frames, depth_scale, args)
    finally:
        stop.set()
        summary = ready.get(timeout=60)
        child.join(timeout=30)
    return {
        "preset": args.preset,
        "precision": args.precision,
        "rate_hz": rate,
        "requests": n,
        "threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "rows": rows,
        "load": load | {"server_dropped": summary["dropped"], "server_calls": summary["calls"]},
        "server_exitcode": child.exitcode,  # 0: the server drained and exited cleanly
    }


def row(mode: str, in_process: list[float], through: list[float]) -> dict[str, Any]:
    base, served = percentiles(in_process), percentiles(through)
    return {
        "mode": mode,
        "in_process_p50_ms": base["p50_ms"],
        "in_process_p99_ms": base["p99_ms"],
        "served_p50_ms": served["p50_ms"],
        "served_p99_ms": served["p99_ms"],
        "p50_ratio": served["p50_ms"] / base["p50_ms"],
        "p99_overhead_ms": served["p99_ms"] - base["p99_ms"],
    }


def load_run(
    address: str,
    readings: list[Reading],
    frames: list[dict[str, np.ndarray]],
    depth_scale: dict[str, float],
    args: argparse.Namespace,
) -> dict:
    """``--load-clients`` sessions at once, each a control loop calling at ``--rate``; a failed call is
    counted and the loop goes on."""
    count, raw = int(args.load_seconds * args.rate), args.load_mode == "raw"
    times: list[list[float]] = [[] for _ in range(args.load_clients)]
    errors: list[str] = []

    def client(index: int) -> None:
        with RemotePolicy(address, seed=index, action_steps=1, raw=raw) as remote:

            def call(i: int) -> None:
                try:
                    if raw:
                        raw_step(remote, readings[(i + index) % len(readings)], depth_scale)
                    else:
                        remote.step(frames[(i + index) % len(frames)])
                except ServerError as error:
                    errors.append(str(error))

            times[index] = paced(count, args.rate, call, args.load_seconds)

    threads = [threading.Thread(target=client, args=(i,)) for i in range(args.load_clients)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    every = [t for client_times in times for t in client_times]
    return {
        "clients": args.load_clients,
        "seconds": args.load_seconds,
        "mode": args.load_mode,
        "requests": len(every),
        "errors": len(errors),
        "first_error": errors[0] if errors else None,
        **percentiles(every),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="fast", help="TransDex preset (fast, paper, cpu, tiny)")
    parser.add_argument(
        "--precision",
        choices=[*PRECISIONS, "compiled"],
        default="fp32",
        help="the policy's, both sides (compiled: fp32 through transdex.inference.compile_model)",
    )
    parser.add_argument("--requests", type=int, default=300, help="requests per row")
    parser.add_argument("--rate", type=float, default=10.0, help="requests per second per client")
    parser.add_argument(
        "--seconds", type=float, default=3.0, help="seconds of demonstration recorded, cycled"
    )
    parser.add_argument("--load-clients", type=int, default=4)
    parser.add_argument("--load-seconds", type=float, default=60.0)
    parser.add_argument("--load-mode", choices=["raw", "observation"], default="raw")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    result = measure(args)
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"transdex {result['preset']}, {result['requests']} requests per row at {result['rate_hz']:g} Hz, "
        f"torch threads {result['threads']}, {result['cpus']} CPUs, load average {result['load_average_1min']:.2f}"
    )
    columns = [
        "mode",
        "in_process_p50_ms",
        "in_process_p99_ms",
        "served_p50_ms",
        "served_p99_ms",
        "p50_ratio",
        "p99_overhead_ms",
    ]
    print(" | ".join(columns))
    for r in result["rows"]:
        print(" | ".join(f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c]) for c in columns))
    load = result["load"]
    print(
        f"load: {load['clients']} clients x {load['seconds']:g} s at {result['rate_hz']:g} Hz ({load['mode']}): "
        f"{load['requests']} requests, {load['errors']} errors, {load['server_dropped']} dropped, "
        f"p50 {load['p50_ms']:.1f} ms, p99 {load['p99_ms']:.1f} ms"
    )
    print(f"server exit code: {result['server_exitcode']}")


if __name__ == "__main__":
    sys.exit(main())
