"""`transdex sim record`: one session of a scripted expert, written in raw session format v1.

Every stream goes through the same writers a lab's devices' files are read back with, each device
on its own clock: a random offset per device (recorded in the manifest, as a real rig's clock
calibration would give) and sample-time jitter. Everything random comes from ``SeedSequence(seed)``,
so the same command gives the same bytes.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from formats.atomic import atomic_path
from formats.errors import ConfigError
from formats.manus_csv import MANUS_CHANNELS, GloveLog, write_manus_csv
from formats.motive_csv import MotiveTake, RigidBodyTrack, write_motive_csv
from formats.realsense_bag import RealSenseBagWriter
from formats.realsense_rosbag2 import RealSenseRosbag2Writer
from formats.rig import CameraSpec, Rig, read_rig
from formats.robot_csv import RobotLog, write_robot_csv
from formats.robot_rosbag2 import write_robot_rosbag2
from formats.session import manifest_document, write_manifest
from formats.tactile_log import TactileLogWriter, TactileWriter
from formats.tactile_rosbag2 import TactileRosbag2Writer
from transdex.geometry.transforms import pose6_from_matrix
from transdex.sim.experts.base import Command, Expert, Outcome, objects_source
from transdex.sim.experts.registry import make_expert
from transdex.sim.operator_model import OperatorNoiseConfig, glove_from_hand, mocap_from_ee, occlusion_mask
from transdex.sim.perturbation import PerturbationConfig, PerturbedExpert
from transdex.sim.rollout import run
from transdex.sim.scene import RigScene
from transdex.sim.sensors import RigSensors, SensorConfig

logger = logging.getLogger(__name__)

SESSION_START = "2026-01-01T09:00:00Z"  # fixed: the same seed gives the same bytes
SEED_STREAMS = (
    "expert",
    "clock",
    "tactile",
    "glove",
    "mocap",
    "occlusion",
    "depth",
    "jitter",
    "perturbation",
)  # never reorder


@dataclass(frozen=True)
class RecordConfig:
    """How a simulated session is recorded."""

    seconds: float | None = None  # None: time_limit x the expert's own duration
    # Without seconds, the sim time over the expert's duration: 1.5 records the hold that follows the task for as
    # long as the closed loop's default episode runs; on shake, policies trained on such demonstrations did worse
    # (docs/sim/experts.md), so it is off by default.
    time_limit: float = 1.0
    camera_rate_hz: float | None = None  # None: the rig's (30 Hz); the samples use a lower rate
    glove_rate_hz: float = 60.0  # Manus Core streams ergonomics at 60-120 Hz
    max_clock_offset_s: float = 0.2  # each device's clock is off the session clock by up to this
    timestamp_jitter_s: float = 0.0004  # host timestamping jitter of robot, tactile and glove samples
    camera_jitter_s: float = 0.001
    bag_compression: str | None = "lz4"  # "bz2" for the shipped samples (half the size, slower to write)
    # "ros1": librealsense's ROS1 bag files; "ros2": rosbag2 folders as the RealSense ROS 2 wrapper records.
    bag_format: str = "ros1"
    # "log": robot.csv and tactile.tactile; "ros2": both as rosbag2 folders (formats/robot_rosbag2.py,
    # tactile_rosbag2.py). Apart from bag_format: a ROS 2 camera rig often logs the robot and PaXini's
    # pads outside ROS, and the tactile topic's message layout is our convention, not a driver's.
    robot_tactile_format: str = "log"
    ros2_storage: str = "mcap"  # rosbag2 storage: "mcap" (ROS 2 Jazzy's default) or "sqlite3" (Humble's)
    operator: OperatorNoiseConfig = field(default_factory=OperatorNoiseConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    # DART-style recoveries (transdex.sim.perturbation): executed commands pushed off the expert's, which are
    # recorded; None records the expert as it is.
    perturbation: PerturbationConfig | None = None


@dataclass(frozen=True)
class RecordSummary:
    """What ``record_session`` wrote."""

    session_dir: Path
    task: str
    seed: int
    outcome: Outcome
    sim_seconds: float
    wall_seconds: float
    frames: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        return {
            "session_dir": str(self.session_dir),
            "task": self.task,
            "seed": self.seed,
            "success": self.outcome.success,
            "reason": self.outcome.reason,
            "score": self.outcome.score,
            "metrics": self.outcome.metrics,
            "sim_seconds": self.sim_seconds,
            "wall_seconds": self.wall_seconds,
            "realtime_factor": self.sim_seconds / self.wall_seconds if self.wall_seconds else None,
            "frames": self.frames,
        }


class _Schedule:
    """Sample times of one device: every 1/rate s of session time, stamped on the device's clock."""

    def __init__(self, rate_hz: float, lead_s: float, jitter_s: float, rng: np.random.Generator):
        self.period = 1.0 / rate_hz
        self.lead_s = lead_s
        self.jitter_s = jitter_s
        self.rng = rng
        self.next_t = 0.0
        self.last_stamp = -np.inf

    def due(self, t_s: float) -> float | None:
        """The device timestamp if a sample is due at session time ``t_s``, else None."""
        if t_s + 1e-9 < self.next_t:
            return None
        self.next_t += self.period
        stamp = t_s + self.lead_s + (self.rng.normal(0.0, self.jitter_s) if self.jitter_s else 0.0)
        stamp = max(stamp, self.last_stamp + 1e-6)  # jitter never reorders samples
        self.last_stamp = stamp
        return stamp


def record_session(
    task: str,
    out_dir: Path,
    seed: int,
    config: RecordConfig = RecordConfig(),
    rig_path: Path | None = None,
    progress: Callable[[float, float], None] | None = None,
    expert: Expert | None = None,
) -> RecordSummary:
    """Run the ``task`` expert with ``seed`` in the simulated rig and write the session to ``out_dir``.

    ``expert`` replaces the registered expert of ``task`` (any controller following the Expert protocol).
    """
    from formats.rig import default_rig_path

    started = time.perf_counter()
    rig_path = Path(rig_path) if rig_path is not None else default_rig_path()
    rig = read_rig(rig_path)
    rngs = seed_streams(seed)
    rng_clock, rng_jitter = rngs["clock"], rngs["jitter"]
    expert = expert if expert is not None else make_expert(task)
    # Device clock = session clock + lead; the manifest's clock_offset_s is -lead. Motive stamps frame k
    # at k / rate from the take's start, which is the session's start here.
    leads = {
        name: float(rng_clock.uniform(0.0, 2 * config.max_clock_offset_s))
        for name in ["robot", "tactile", "glove"] + [f"camera/{c.name}" for c in rig.cameras]
    } | {"mocap": 0.0}
    camera_rate = config.camera_rate_hz or None

    out_dir = Path(out_dir)
    with atomic_path(out_dir) as staging, RigScene(rig, expert.scene_config) as scene:
        staging.mkdir(parents=True)
        (staging / "cameras").mkdir()
        shutil.copyfile(rig_path, staging / "rig.yaml")
        expert.setup(scene, rngs["expert"])
        duration = config.seconds if config.seconds is not None else config.time_limit * expert.duration_s
        transparent = tuple(o.body for o in expert.objects if o.transparent)

        robot_rows: list[tuple[float, npt.NDArray, npt.NDArray, npt.NDArray]] = []
        glove_rows: list[tuple[float, npt.NDArray]] = []
        mocap_rows: list[tuple[float, npt.NDArray]] = []
        counts = {"tactile": 0} | {f"camera/{c.name}": 0 for c in rig.cameras}
        schedules = {
            "robot": _Schedule(rig.robot_rate_hz, leads["robot"], config.timestamp_jitter_s, rng_jitter),
            "tactile": _Schedule(
                rig.tactile_rate_hz, leads["tactile"], config.timestamp_jitter_s, rng_jitter
            ),
            "glove": _Schedule(config.glove_rate_hz, leads["glove"], config.timestamp_jitter_s, rng_jitter),
            # Motive stamps frames by their index: no jitter, exact 1/rate steps.
            "mocap": _Schedule(rig.mocap.rate_hz, leads["mocap"], 0.0, rng_jitter),
        } | {
            f"camera/{c.name}": _Schedule(
                camera_rate or c.rate_hz, leads[f"camera/{c.name}"], config.camera_jitter_s, rng_jitter
            )
            for c in rig.cameras
        }

        sensors = RigSensors(scene, transparent, config.sensors, rngs["tactile"], rngs["depth"])
        perturbed = (
            None
            if config.perturbation is None
            else PerturbedExpert(expert, config.perturbation, rngs["perturbation"])
        )
        device_files = _device_files(config)
        bags = {c.name: _camera_writer(staging, c, config) for c in rig.cameras}
        tactile_writer = _tactile_writer(staging / device_files["tactile"][1], rig, config)

        def hook(t: float, scene: RigScene, executed: Command) -> None:
            # The robot log, glove and mocap hold what the operator commanded, not a perturbation's push.
            command = executed if perturbed is None or perturbed.intended is None else perturbed.intended
            stamp = schedules["robot"].due(t)
            if stamp is not None:
                ee6 = pose6_from_matrix(command.base_from_ee, rig.ee_reference)
                robot_rows.append((stamp, scene.joint_positions(), ee6, command.hand_q.copy()))
            stamp = schedules["glove"].due(t)
            if stamp is not None:
                glove_rows.append((stamp, command.hand_q.copy()))
            stamp = schedules["mocap"].due(t)
            if stamp is not None:
                mocap_rows.append((stamp, command.base_from_ee.copy()))
            stamp = schedules["tactile"].due(t)
            if stamp is not None:
                tactile_writer.add_frame(stamp, sensors.tactile_forces())
                counts["tactile"] += 1
            for camera in rig.cameras:
                name = f"camera/{camera.name}"
                stamp = schedules[name].due(t)
                if stamp is not None:
                    depth_mm, color = sensors.camera_frame(camera)
                    bags[camera.name].add_frame(stamp, depth_mm, color)
                    counts[name] += 1

        try:
            run(
                scene,
                expert if perturbed is None else perturbed,
                duration,
                [hook],
                progress=None if progress is None else (lambda t: progress(t, duration)),
            )
        finally:
            for bag in bags.values():
                bag.close()
            tactile_writer.close()
        outcome = expert.outcome(scene)

        _write_robot(staging / device_files["robot"][1], rig, robot_rows, config)
        _write_glove(staging / "glove.csv", rig, glove_rows, config.operator, rngs["glove"])
        _write_mocap(
            staging / "mocap.csv", rig, mocap_rows, config.operator, rngs["mocap"], rngs["occlusion"]
        )
        counts |= {"robot": len(robot_rows), "glove": len(glove_rows), "mocap": len(mocap_rows)}
        stream_files = {
            "robot": (*device_files["robot"], rig.robot_rate_hz),
            "glove": ("manus_csv", "glove.csv", config.glove_rate_hz),
            "mocap": ("motive_csv", "mocap.csv", rig.mocap.rate_hz),
            "tactile": (*device_files["tactile"], rig.tactile_rate_hz),
        }
        stream_files |= {
            f"camera/{c.name}": (*BAG_FORMATS[config.bag_format](c.name), camera_rate or c.rate_hz)
            for c in rig.cameras
        }
        manifest = manifest_document(
            rig="rig.yaml",
            task=task,
            operator="scripted-expert",
            success=outcome.success,
            start_time=SESSION_START,
            streams={
                name: {"kind": kind, "path": path, "clock_offset_s": -leads[name], "rate_hz": float(rate)}
                for name, (kind, path, rate) in stream_files.items()
            },
            notes=f"simulated by transdex sim record; outcome: {outcome.reason}",
            source={
                "simulator": "pybullet",
                "seed": seed,
                "score": outcome.score,
                "reason": outcome.reason,
                **(
                    {}
                    if config.perturbation is None
                    else {
                        "perturbation_std_m": config.perturbation.position_std_m,
                        "perturbation_time_constant_s": config.perturbation.time_constant_s,
                    }
                ),
                **objects_source(expert.objects),
            },
        )
        write_manifest(staging, manifest)
    logger.info("recorded %s seed %d: %s", task, seed, outcome.reason)
    return RecordSummary(out_dir, task, seed, outcome, duration, time.perf_counter() - started, counts)


# Per bag format: the stream kind and the path of a camera's bag in the session.
BAG_FORMATS: dict[str, Callable[[str], tuple[str, str]]] = {
    "ros1": lambda name: ("realsense_bag", f"cameras/{name}.bag"),
    "ros2": lambda name: ("realsense_rosbag2", f"cameras/{name}"),
}


def _camera_writer(staging: Path, camera: CameraSpec, config: RecordConfig) -> RealSenseBagWriter:
    """The bag writer of one camera in the session being written, in ``config.bag_format``."""
    if config.bag_format not in BAG_FORMATS:
        raise ConfigError("bag_format", f"{config.bag_format!r}, expected one of {', '.join(BAG_FORMATS)}")
    path = staging / BAG_FORMATS[config.bag_format](camera.name)[1]
    if config.bag_format == "ros2":
        return RealSenseRosbag2Writer.create(path, camera.intrinsics, config.ros2_storage)
    return RealSenseBagWriter.create(path, camera.intrinsics, camera.depth_scale_m, config.bag_compression)


# Per robot_tactile_format: the stream kind and the path in the session of the robot and tactile streams.
DEVICE_FORMATS: dict[str, dict[str, tuple[str, str]]] = {
    "log": {"robot": ("robot_csv", "robot.csv"), "tactile": ("tactile_log", "tactile.tactile")},
    "ros2": {"robot": ("robot_rosbag2", "robot"), "tactile": ("tactile_rosbag2", "tactile")},
}


def _device_files(config: RecordConfig) -> dict[str, tuple[str, str]]:
    if config.robot_tactile_format not in DEVICE_FORMATS:
        raise ConfigError(
            "robot_tactile_format",
            f"{config.robot_tactile_format!r}, expected one of {', '.join(DEVICE_FORMATS)}",
        )
    return DEVICE_FORMATS[config.robot_tactile_format]


def _tactile_writer(path: Path, rig: Rig, config: RecordConfig) -> TactileWriter:
    """The tactile writer of the session being written, in ``config.robot_tactile_format``."""
    pads = ([p.name for p in rig.tactile.pads], [p.taxel_count for p in rig.tactile.pads])
    if config.robot_tactile_format == "ros2":
        return TactileRosbag2Writer.create(path, *pads, config.ros2_storage)
    return TactileLogWriter.create(path, *pads)


def _write_robot(path: Path, rig: Rig, rows: list, config: RecordConfig) -> None:
    hand_idx = rig.hand_action_indices
    log = RobotLog(
        t_s=np.array([r[0] for r in rows]),
        joint_names=rig.joint_names,
        joint_positions=np.array([r[1] for r in rows]),
        target_ee=np.array([r[2] for r in rows]),
        hand_joint_names=tuple(rig.joint_names[i] for i in hand_idx),
        hand_targets=np.array([r[3] for r in rows]),
    )
    if config.robot_tactile_format == "ros2":
        write_robot_rosbag2(path, log, rig.ee_reference, config.ros2_storage)
    else:
        write_robot_csv(path, log)


def _write_glove(
    path: Path, rig: Rig, rows: list, noise: OperatorNoiseConfig, rng: np.random.Generator
) -> None:
    t = np.array([r[0] for r in rows])
    values = glove_from_hand(rig, np.array([r[1] for r in rows]), noise, rng)
    order = [rig.glove.channels.index(c) for c in MANUS_CHANNELS]
    elapsed = t - t[0] + 1.0  # Manus counts from its own start
    clock = tuple(f"09:00:{s:06.3f}" for s in elapsed % 60.0)
    write_manus_csv(
        path, GloveLog(np.arange(len(t), dtype=np.int64), t, clock, MANUS_CHANNELS, values[:, order])
    )


def _write_mocap(
    path: Path,
    rig: Rig,
    rows: list,
    noise: OperatorNoiseConfig,
    rng: np.random.Generator,
    rng_occlusion: np.random.Generator,
) -> None:
    t = np.arange(len(rows)) / rig.mocap.rate_hz  # Motive's frame clock
    positions, quats = mocap_from_ee(rig, np.array([r[1] for r in rows]), noise, rng)
    hidden = occlusion_mask(t, noise, rng_occlusion)
    positions[hidden] = np.nan
    quats[hidden] = np.nan
    track = RigidBodyTrack(rig.mocap.rigid_body, "1", positions, quats, None)
    frames = np.arange(len(t), dtype=np.int64)
    write_motive_csv(
        path,
        MotiveTake(
            format_version="1.23",
            take_name="transdex-sim",
            capture_frame_rate=rig.mocap.rate_hz,
            export_frame_rate=rig.mocap.rate_hz,
            capture_start_time="2026-01-01 09.00.00.000 AM",
            total_frames=len(t),
            rotation_type="Quaternion",
            length_units="Meters",
            frame=frames,
            t_s=t,
            rigid_bodies={rig.mocap.rigid_body: track},
            markers={},
        ),
    )


def seed_streams(seed: int) -> dict[str, np.random.Generator]:
    """The independent generators of an episode with ``seed``, one per use (``SEED_STREAMS``).

    Recording, expert-only evaluation and closed-loop evaluation all draw from these, so the same seed
    gives the same object, pose, timing and sensor noise whichever of them runs it.
    """
    sequences = np.random.SeedSequence(seed).spawn(len(SEED_STREAMS))
    return {name: np.random.default_rng(s) for name, s in zip(SEED_STREAMS, sequences)}


def expert_rng(seed: int) -> np.random.Generator:
    """The expert's generator for ``seed``: object, pose and timing of the recorded episode."""
    return seed_streams(seed)["expert"]


def evaluate_expert(
    task: str,
    seed: int,
    seconds: float | None = None,
    rig_path: Path | None = None,
    categories: tuple[str, ...] | None = None,
) -> Outcome:
    """Run the ``task`` expert for ``seed`` without recording any sensor, and judge its outcome;
    ``categories`` replaces the glassware categories it draws from (``make_expert``)."""
    from formats.rig import default_rig_path

    rig = read_rig(Path(rig_path) if rig_path is not None else default_rig_path())
    expert = make_expert(task, categories)
    with RigScene(rig, expert.scene_config) as scene:
        expert.setup(scene, expert_rng(seed))
        run(scene, expert, seconds if seconds is not None else expert.duration_s)
        return expert.outcome(scene)


@dataclass(frozen=True)
class ExpertReport:
    """``evaluate_experts``' result: one outcome per seed 0..N-1; ``to_dict`` is ``sim experts --json``."""

    task: str
    outcomes: list[Outcome]

    @property
    def successes(self) -> int:
        return sum(o.success for o in self.outcomes)

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "seeds": len(self.outcomes),
            "successes": self.successes,
            "success_rate": self.successes / len(self.outcomes),
            "outcomes": [
                {"seed": i, "success": o.success, "reason": o.reason, "score": o.score}
                for i, o in enumerate(self.outcomes)
            ],
        }


def evaluate_experts(
    task: str, seeds: int, progress: Callable[[int, int], None] | None = None
) -> ExpertReport:
    """``evaluate_expert`` of ``task`` for seeds 0..seeds-1; ``progress(done, total)`` after each."""
    outcomes = []
    for seed in range(seeds):
        outcomes.append(evaluate_expert(task, seed))
        if progress is not None:
            progress(seed + 1, seeds)
    return ExpertReport(task, outcomes)
