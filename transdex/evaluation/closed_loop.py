"""Closed-loop evaluation of a trained policy in the simulated rig (``transdex eval policy --sim TASK``).

Example (through the CLI)::

    transdex eval policy --checkpoint runs/pour/policy.pt --sim pour --episodes 20 --seed 1000

Each episode ``i`` takes seed ``seed + i``. The task's scripted expert sets the scene up from that seed
(object, pose and timing, as ``transdex sim record`` with the seed would), then the policy drives the
rig. At every frame of the dataset clock (the ``fps`` the policy's dataset was converted at) the rig's
sensor models read the scene (``transdex.sim.sensors``: D435 depth with the transparent-surface
corruption, taxel forces) and the frame's observations are built as conversion builds them
(``ObservationBuilder``, ``states``, ``force_images``). The policy returns action chunks; one action is
executed per frame: over the frame the command moves linearly, at the robot's control rate, from the
previous frame's action (the target reached now) to this frame's (docs/formats/dataset.md, "Actions").

Judging: the expert that set the scene up judges it, from the world state alone. None of its commands
is computed; it observes the scene after every control tick and its ``outcome`` gives success, score
and failure mode by the paper's criteria (docs/sim/experts.md): pour by where the water ends up, shake
by a lifted thumb-index grasp and the seconds of swinging after it, rotate by the cup's turn. Nothing
rides on the expert's schedule, so a policy slower than the demonstrations is judged on what it did:
an episode runs to ``time_limit`` times the expert's own duration (1.5 by default).

Settings (the paper's Table 3, in simulation):

- ``seen``: objects from the demonstrations' own categories and shape distribution;
- ``unseen_objects``: a glassware category none of the task's demonstrations holds
  (``UNSEEN_CATEGORIES``);
- ``strong_depth``: every camera's depth much worse (``STRONG_DEPTH``), standing in for the lighting
  and background changes of the paper's perturbation tests.

Outputs in ``OUT_DIR`` (default: ``closed_loop/<task>-<setting>/`` beside the checkpoint, ``-int8`` appended
for int8): ``report.md``, ``report.json`` and ``rollout_<seed>.rrd`` for the first ``rrd_episodes`` episodes.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from formats.atomic import write_text_atomic
from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError, FormatError
from formats.rig import Rig
from transdex import keys, names
from transdex.checkpoint import load_checkpoint
from transdex.geometry.transforms import matrix_from_pose6, pose6_from_matrix
from transdex.inference import POLICY_KIND, Policy, load_policy
from transdex.keys import TASKS
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.live import LiveObservations
from transdex.pipeline.observations import CameraFrame
from transdex.policy_api import ActionChunk, SteppedPolicy
from transdex.robot.assembly import RobotModel
from transdex.sim.depth_model import D435NoiseConfig, TransparentCorruptionConfig
from transdex.sim.experts.base import Command, Expert, Outcome, objects_source
from transdex.sim.experts.registry import UNSEEN_CATEGORIES, make_expert
from transdex.sim.privileged import object_pose, object_shape
from transdex.sim.recorder import seed_streams
from transdex.sim.rollout import run
from transdex.sim.scene import RigScene
from transdex.sim.sensors import RigSensors, SensorConfig
from transdex.temporal_ensemble import TemporalEnsemble
from transdex.training.policy_dataset import observation_keys

logger = logging.getLogger(__name__)

# Depth for the strong_depth setting: three times the stereo noise (a dim, low-texture scene) and every
# glass pixel fully corrupted with a wider lost silhouette and larger refraction shifts.
STRONG_DEPTH = SensorConfig(
    depth_noise=D435NoiseConfig(subpixel=0.24),
    corruption=TransparentCorruptionConfig(
        severity_range=(0.9, 1.0), edge_width_px=6.0, refraction_shift_px=12.0
    ),
)
Z_95 = 1.959963984540054  # two-sided 95% normal quantile
TIME_LIMIT = 1.5  # an episode's length over the expert's own duration for the seed, by default
# The observations that need the cameras: a policy reading none of them (a state-only one, a replay) skips rendering.
CAMERA_KEYS = frozenset({keys.GLOBAL_CLOUD_ZARR, keys.HAND_OBJECT_CLOUD, keys.HAND_OBJECT_CLOUD_VISION})


@dataclass(frozen=True)
class ClosedLoopConfig:
    """What ``evaluate_closed_loop`` runs."""

    task: str
    episodes: int = 10
    seed: int = 1000  # episode i uses seed + i; demonstrations recorded with seeds 0..N-1 stay clear of it
    setting: str = "seen"  # one of names.CLOSED_LOOP_SETTINGS
    rrd_episodes: int = 1  # the first this many episodes are also written as Rerun recordings
    action_steps: int | None = None  # actions executed per chunk; None: all pred_T
    time_limit: float = TIME_LIMIT
    precision: str = "fp32"  # "int8": the in-process policy quantised (transdex.models.quantize)
    # ACT's temporal ensemble (transdex.temporal_ensemble) with this coefficient: a chunk every frame, averaged
    temporal_ensemble: float | None = None
    ensemble_arm_only: bool = False  # the ensemble averages the arm; the hand runs chunk by chunk
    ensemble_hand: float | None = None  # the hand's own coefficient (default temporal_ensemble's)

    @property
    def policy_action_steps(self) -> int | None:
        """Frames per chunk the stepped policy is asked for: every frame under a temporal ensemble."""
        return 1 if self.temporal_ensemble is not None else self.action_steps

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ConfigError("task", f"{self.task!r}, expected one of {', '.join(TASKS)}")
        if self.setting not in names.CLOSED_LOOP_SETTINGS:
            raise ConfigError(
                "setting", f"{self.setting!r}, expected one of {', '.join(names.CLOSED_LOOP_SETTINGS)}"
            )
        if self.precision not in names.PRECISIONS:
            raise ConfigError(
                "precision", f"{self.precision!r}, expected one of {', '.join(names.PRECISIONS)}"
            )
        if self.temporal_ensemble is not None and self.action_steps not in (None, 1):
            raise ConfigError(
                "action_steps",
                f"{self.action_steps} with a temporal ensemble, which needs a chunk every frame",
            )
        if self.temporal_ensemble is None and (self.ensemble_arm_only or self.ensemble_hand is not None):
            name = "ensemble_arm_only" if self.ensemble_arm_only else "ensemble_hand"
            raise ConfigError(name, "set without a temporal_ensemble coefficient")
        if self.ensemble_arm_only and self.ensemble_hand is not None:
            raise ConfigError("ensemble_hand", "set with ensemble_arm_only, whose hand is not averaged")
        if self.time_limit < 1.0:
            raise ConfigError("time_limit", f"{self.time_limit}, expected >= 1 (times the expert's duration)")
        if self.episodes < 1 or self.rrd_episodes < 0:
            raise ConfigError(
                "episodes", f"{self.episodes} episodes, {self.rrd_episodes} recorded, expected >= 1 and >= 0"
            )


@dataclass(frozen=True)
class EpisodeResult:
    """One closed-loop episode."""

    seed: int
    success: bool
    score: float
    reason: str
    object_id: str
    metrics: dict[str, float]
    sim_s: float
    wall_s: float
    chunks: int
    rrd: str | None = None


@dataclass(frozen=True)
class ClosedLoopReport:
    """What ``evaluate_closed_loop`` measured; ``to_dict`` is the CLI's ``--json`` object."""

    checkpoint: str
    policy: str
    task: str
    setting: str
    episodes: list[EpisodeResult]
    success_rate: float
    success_ci95: tuple[float, float]  # Wilson score interval of the success rate
    mean_score: float  # the paper's scores: 1, 0.5 (shake too small), 0
    failure_modes: dict[str, int]
    wall_s: float
    report_path: str | None = None
    json_path: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self, timings: bool = True) -> dict[str, Any]:
        """JSON-ready; ``timings=False`` leaves the wall times out (report.json: only what the seeds decide)."""
        out = json.loads(json.dumps(asdict(self), default=str))
        if not timings:
            out.pop("wall_s")
            for episode in out["episodes"]:
                episode.pop("wall_s")
        return out


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion: sound at 0 or n successes, unlike the normal one."""
    if trials <= 0:
        raise ValueError("wilson_interval: trials must be >= 1")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def dataset_conversion(reader: DatasetReader) -> ConvertConfig:
    """The conversion settings a dataset was made with (recorded per episode by ``transdex convert``)."""
    documents = {
        json.dumps(e.extra["conversion"], sort_keys=True) for e in reader.episodes if "conversion" in e.extra
    }
    if not documents:
        raise FormatError(
            reader.path,
            "episodes.extra.conversion",
            "missing",
            "a dataset written by transdex convert (it records its conversion settings)",
        )
    if len(documents) > 1:
        raise FormatError(
            reader.path,
            "episodes.extra.conversion",
            "episodes converted with different settings",
            "one conversion setting per dataset",
        )
    return ConvertConfig.from_dict(json.loads(documents.pop()))


class PolicyController:
    """Drives the rig from a policy through the recordings' sensor models; the expert observes, to judge.

    Follows the ``Controller`` protocol of ``transdex.sim.rollout``.
    """

    def __init__(
        self,
        policy: SteppedPolicy,
        judge: Expert,
        sensors: RigSensors,
        robot: RobotModel,
        convert: ConvertConfig,
        keys_read: tuple[str, ...],
        log: dict[str, list] | None = None,
    ):
        self.policy = policy
        self.judge = judge
        self.sensors = sensors
        self.rig: Rig = sensors.scene.rig
        self.robot = robot
        self.live = LiveObservations(self.rig, robot, convert)
        self.period = 1.0 / convert.fps
        self.keys_read = keys_read
        self.log = log  # per-frame arrays of the rollout, for its Rerun view
        self.frame = -1
        self.chunk: ActionChunk | None = None
        self.chunks = 0
        self.start = self.target = np.zeros(
            6 + len(self.rig.hand_action_joints), dtype=np.float32
        )  # set at frame 0
        self.privileged = {}  # the privileged-state policy's inputs, from what the recorder writes of the scene
        for key, read in ((keys.OBJECT_POSE, object_pose), (keys.OBJECT_SHAPE, object_shape)):
            if key in keys_read:
                value = read(objects_source(judge.objects))
                if value is None:
                    raise ConfigError("policy", f"reads {key}, which the {judge.task} scene does not record")
                self.privileged[key] = value
        self.policy.reset()

    def command(self, t_s: float, scene: RigScene) -> Command:
        if t_s + 1e-9 >= (self.frame + 1) * self.period:
            self.frame += 1
            # The frame's interval starts where the last one was headed (at the first frame: where the robot is).
            self.start = self.target if self.frame > 0 else self._current(scene)
            self._step_policy(t_s, scene)
            self.target = self._action(self.frame)
        return self._command_at(t_s)

    def observe(self, t_s: float, scene: RigScene) -> None:
        self.judge.observe(t_s, scene)

    def _step_policy(self, t_s: float, scene: RigScene) -> None:
        q = scene.joint_positions()
        link_poses, taxel_positions = self.live.kinematics(q)
        forces = self.sensors.tactile_forces(link_poses, taxel_positions)
        images = None
        if self.log is not None or CAMERA_KEYS & set(
            self.keys_read
        ):  # render only for a reader of the clouds
            images = [CameraFrame(c.name, *self.sensors.camera_frame(c)) for c in self.rig.cameras]
        frame = self.live.frame(q, link_poses, taxel_positions, forces, images) | self.privileged
        chunk = self.policy.step({key: frame[key] for key in self.keys_read})
        if chunk is not None:
            self.chunk = chunk
            self.chunks += 1
        if self.log is not None:
            action = self._action(self.frame)
            for key, value in {
                **frame,
                keys.JOINT_POSITIONS: q.astype(np.float32),
                keys.TIMESTAMP: t_s,
                keys.ARM_ACTION: action[:6],
                keys.HAND_ACTION: action[6:],
            }.items():
                self.log.setdefault(key, []).append(np.asarray(value))

    def _action(self, frame: int) -> npt.NDArray[np.float32]:
        """The chunk's action (22,) for ``frame``: the target reached at the next frame."""
        assert self.chunk is not None  # the policy answers on the first frame of an episode
        return self.chunk.action[frame - self.chunk.frame_index]

    def _current(self, scene: RigScene) -> npt.NDArray[np.float32]:
        """The robot's present EE pose and hand joints in the action's form (22,)."""
        ee = pose6_from_matrix(scene.ee_pose(), self.rig.ee_reference)
        return np.concatenate([ee, scene.joint_positions()[self.rig.hand_action_indices]]).astype(np.float32)

    def _command_at(self, t_s: float) -> Command:
        """Between frames the command moves linearly from the last frame's target to this frame's, at the
        control rate, as the demonstrations' commands did."""
        u = min(max(t_s / self.period - self.frame, 0.0), 1.0)
        action = (1.0 - u) * self.start + u * self.target
        base_from_ee = matrix_from_pose6(action[:6].astype(np.float64), self.rig.ee_reference)
        return Command(base_from_ee, action[6:].astype(np.float64))


def _suffix(config: ClosedLoopConfig) -> str:
    """Report folders of a non-default precision or of an ensemble sit beside the plain ones, not over them."""
    precision = "" if config.precision == "fp32" else f"-{config.precision}"
    if config.temporal_ensemble is None:
        return precision
    if config.ensemble_arm_only:
        return precision + "-ensemble-arm"
    return precision + ("-ensemble" if config.ensemble_hand is None else "-ensemble-hand")


def evaluate_closed_loop(
    checkpoint: str | Path,
    config: ClosedLoopConfig,
    dataset: str | Path | None = None,
    out_dir: str | Path | None = None,
    device: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
    policy: SteppedPolicy | None = None,
) -> ClosedLoopReport:
    """Run ``config.episodes`` closed-loop episodes of the policy at ``checkpoint`` and write the report.

    ``dataset``: the dataset the policy was trained on, for its rig and conversion settings; default: the
    one recorded in the checkpoint. ``policy``: what steps the checkpoint's policy, if not in-process (a
    ``transdex.client.RemotePolicy`` of a server serving it); its seed and action_steps are the config's.
    """
    started = time.perf_counter()
    checkpoint = Path(checkpoint)
    name, model = load_policy(checkpoint, device, config.precision if policy is None else "fp32")
    reader = DatasetReader.open(dataset if dataset is not None else trained_on(checkpoint))
    rig, convert = reader.rig(), dataset_conversion(reader)
    robot = RobotModel.from_rig(rig)
    ensemble = config.temporal_ensemble
    if policy is None:
        policy = Policy(model, device, seed=config.seed, action_steps=config.policy_action_steps)
    if ensemble is not None:
        policy = TemporalEnsemble(policy, ensemble, config.ensemble_arm_only, config.ensemble_hand)
    keys_read = observation_keys(model.config)
    out_dir = (
        Path(out_dir)
        if out_dir is not None
        else checkpoint.parent / "closed_loop" / f"{config.task}-{config.setting}{_suffix(config)}"
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    sensor_config = STRONG_DEPTH if config.setting == "strong_depth" else SensorConfig()
    categories = UNSEEN_CATEGORIES[config.task] if config.setting == "unseen_objects" else None

    results = []
    for i in range(config.episodes):
        seed = config.seed + i
        rrd = out_dir / f"rollout_{seed}.rrd" if i < config.rrd_episodes else None
        results.append(
            _episode(
                policy,
                make_expert(config.task, categories),
                rig,
                robot,
                convert,
                keys_read,
                sensor_config,
                seed,
                rrd,
                config.time_limit,
            )
        )
        logger.info("%s %s seed %d: %s", config.task, config.setting, seed, results[-1].reason)
        if progress is not None:
            progress(i + 1, config.episodes)

    successes = sum(r.success for r in results)
    report = ClosedLoopReport(
        checkpoint=str(checkpoint),
        policy=name,
        task=config.task,
        setting=config.setting,
        episodes=results,
        success_rate=successes / len(results),
        success_ci95=wilson_interval(successes, len(results)),
        mean_score=float(np.mean([r.score for r in results])),
        failure_modes=dict(sorted(Counter(r.reason for r in results if not r.success).items())),
        wall_s=time.perf_counter() - started,
        extra={
            "dataset": str(reader.path),
            "fps": convert.fps,
            "seed": config.seed,
            "action_steps": policy.action_steps,
            "time_limit": config.time_limit,
            "device": device,
            "precision": config.precision,
            "temporal_ensemble": ensemble,
            "ensemble_arm_only": config.ensemble_arm_only,
            "ensemble_hand": config.ensemble_hand,
        },
    )
    report_path, json_path = out_dir / "report.md", out_dir / "report.json"
    report = replace(report, report_path=str(report_path), json_path=str(json_path))
    write_text_atomic(json_path, json.dumps(report.to_dict(timings=False), indent=2, sort_keys=True) + "\n")
    write_text_atomic(report_path, _markdown(report))
    return report


def trained_on(checkpoint: Path) -> Path:
    """The dataset a policy.pt of ``transdex train policy`` records it was trained on."""
    training = load_checkpoint(checkpoint, kind=POLICY_KIND).config.get("training")
    if not isinstance(training, dict) or not isinstance(training.get("dataset"), str):
        raise FormatError(
            checkpoint,
            "config.training.dataset",
            "missing",
            "a policy.pt from transdex train policy, or --dataset",
        )
    return Path(training["dataset"])


def _episode(
    policy: SteppedPolicy,
    judge: Expert,
    rig: Rig,
    robot: RobotModel,
    convert: ConvertConfig,
    keys_read: tuple[str, ...],
    sensor_config: SensorConfig,
    seed: int,
    rrd: Path | None,
    time_limit: float = TIME_LIMIT,
) -> EpisodeResult:
    started = time.perf_counter()
    rngs = seed_streams(seed)
    policy.seed = seed  # the policy's sampling noise restarts from the episode's seed (reset below)
    log: dict[str, list] | None = {} if rrd is not None else None
    with RigScene(rig, judge.scene_config) as scene:
        judge.setup(scene, rngs["expert"])
        transparent = tuple(o.body for o in judge.objects if o.transparent)
        sensors = RigSensors(scene, transparent, sensor_config, rngs["tactile"], rngs["depth"])
        controller = PolicyController(policy, judge, sensors, robot, convert, keys_read, log)
        duration_s = time_limit * judge.duration_s  # the seed's timing is drawn in setup
        run(scene, controller, duration_s)
        outcome: Outcome = judge.outcome(scene)
    glass = next((o for o in judge.objects if o.role == "glass"), judge.objects[0])
    if rrd is not None and log:
        from transdex.viz.rollout_view import write_rollout_view

        write_rollout_view({k: np.stack(v) for k, v in log.items()}, rig, rrd, f"{seed}-{outcome.reason}")
    return EpisodeResult(
        seed=seed,
        success=outcome.success,
        score=outcome.score,
        reason=outcome.reason,
        object_id=str(glass.description.get("object_id", "")),
        metrics=dict(outcome.metrics),
        sim_s=duration_s,
        wall_s=time.perf_counter() - started,
        chunks=controller.chunks,
        rrd=None if rrd is None else str(rrd),
    )


def _markdown(report: ClosedLoopReport) -> str:
    low, high = report.success_ci95
    lines = [
        f"# Closed-loop evaluation: {report.policy} on {report.task} ({report.setting})",
        "",
        f"- checkpoint: `{report.checkpoint}`",
        f"- dataset: `{report.extra['dataset']}` (frames at {report.extra['fps']:g} Hz)",
        f"- episodes: {len(report.episodes)}, seeds {report.extra['seed']}..{report.extra['seed'] + len(report.episodes) - 1}",
        f"- success: {report.success_rate:.0%} (95% CI {low:.0%}-{high:.0%}), mean score {report.mean_score:.2f}",
        f"- failure modes: {', '.join(f'{k} {v}' for k, v in report.failure_modes.items()) or 'none'}",
        "",
        "| seed | object | outcome | score | chunks | rollout |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {e.seed} | {e.object_id} | {e.reason} | {e.score:g} | {e.chunks} | {Path(e.rrd).name if e.rrd else ''} |"
        for e in report.episodes
    ]
    return "\n".join(lines) + "\n"
