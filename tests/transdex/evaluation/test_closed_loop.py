"""Closed-loop evaluation (transdex/evaluation/closed_loop.py) in the real simulated rig."""

from __future__ import annotations

import numpy as np
import pytest
from factories import HoldExpert, write_small_rig
from scipy.spatial import cKDTree

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError, FormatError
from formats.rig import read_rig
from transdex import keys
from transdex.evaluation.closed_loop import (
    ClosedLoopConfig,
    PolicyController,
    _episode,
    dataset_conversion,
    wilson_interval,
)
from transdex.evaluation.replay import DemonstrationReplay, replay_demonstration
from transdex.geometry.transforms import pose6_from_matrix
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.convert import convert_sessions
from transdex.policy_api import SteppedPolicy
from transdex.robot.assembly import RobotModel
from transdex.sim.experts.registry import make_expert
from transdex.sim.privileged import episode_object_poses, episode_object_shapes
from transdex.sim.recorder import RecordConfig, record_session
from transdex.sim.scene import RigScene, SceneConfig
from transdex.sim.sensors import RigSensors, SensorConfig
from transdex.temporal_ensemble import TemporalEnsemble


def test_wilson_interval_matches_the_textbook_values():
    # Agresti & Coull (1998): 0 of 10 -> [0, 0.278], 5 of 10 -> [0.237, 0.763], 10 of 10 -> [0.722, 1].
    assert np.allclose(wilson_interval(0, 10), (0.0, 0.2775), atol=1e-4)
    assert np.allclose(wilson_interval(5, 10), (0.2366, 0.7634), atol=1e-4)
    assert np.allclose(wilson_interval(10, 10), (0.7225, 1.0), atol=1e-4)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_bad_settings_are_named():
    with pytest.raises(ConfigError, match="task"):
        ClosedLoopConfig(task="stir")
    with pytest.raises(ConfigError, match="setting"):
        ClosedLoopConfig(task="pour", setting="foggy")
    with pytest.raises(ConfigError, match="action_steps"):
        ClosedLoopConfig(task="pour", temporal_ensemble=0.01, action_steps=4)
    with pytest.raises(ConfigError, match="ensemble_arm_only"):
        ClosedLoopConfig(task="pour", ensemble_arm_only=True)
    with pytest.raises(ConfigError, match="ensemble_hand"):
        ClosedLoopConfig(task="pour", ensemble_hand=0.0)
    with pytest.raises(ConfigError, match="ensemble_hand"):
        ClosedLoopConfig(task="pour", temporal_ensemble=0.01, ensemble_arm_only=True, ensemble_hand=0.2)


# A seed each task's expert succeeds on with the small-camera rig; benchmarks/replay.py runs 20 per task (a replay
# costs 20-60 s here, so the suite keeps one each).
REPLAY_SEEDS = {"shake": 3, "pour": 0, "rotate": 3}


@pytest.fixture(scope="module")
def demos(tmp_path_factory: pytest.TempPathFactory):
    """Scripted demonstrations recorded with the small-camera rig (cameras at 10 Hz) and converted, one
    dataset per (task, seed), made when a test first asks for it."""
    root = tmp_path_factory.mktemp("demos")
    rig = write_small_rig(root / "rig.yaml")
    made: dict[tuple[str, int], DatasetReader] = {}

    def demo(task: str, seed: int) -> DatasetReader:
        if (task, seed) not in made:
            summary = record_session(
                task, root / f"{task}-seed{seed}", seed, RecordConfig(camera_rate_hz=10.0), rig
            )
            assert summary.outcome.success, summary.outcome
            convert_sessions(
                [root / f"{task}-seed{seed}"], root / f"{task}-seed{seed}.zarr", None, ConvertConfig()
            )
            made[task, seed] = DatasetReader.open(root / f"{task}-seed{seed}.zarr")
        return made[task, seed]

    return demo


READS = (
    keys.GLOBAL_CLOUD_ZARR,
    keys.HAND_OBJECT_CLOUD,
    keys.STATE,
    keys.TACTILE_POINTS,
    keys.TACTILE_POINTS_MASK,
    keys.FORCE_IMAGE,
)


@pytest.mark.parametrize("task,seed", REPLAY_SEEDS.items())
def test_the_demonstrations_own_actions_succeed_in_closed_loop(demos, task: str, seed: int):
    """Replaying the recorded actions through the closed loop (actions -> executor -> IK -> physics, judged
    as a policy is) repeats the demonstration's success within its own duration (time limit 1: no frame is
    rendered past the dataset's): the action definition and its execution carry it."""
    reader = demos(task, seed)
    result, replay = replay_demonstration(reader, 0, task, seed, observe=READS, time_limit=1.0)
    assert result.success, result
    assert result.chunks == -(-len(replay.frames_seen) // replay.action_steps)
    _assert_observations_match(reader, replay.frames_seen)


def _chamfer_m(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def _assert_observations_match(reader: DatasetReader, frames: list[dict[str, np.ndarray]]) -> None:
    """The closed loop's observations of a replay equal the dataset's frames of the same seed, in value.

    Tolerances (measured on the first seed of each task with the small-camera rig, with margin): the two runs follow the
    same commands, but their depth and tactile noise are drawn at other instants (the recording samples
    each device on its own clock), FPS picks other points of the noisy clouds, and force-limited fingers
    settle a little apart. So clouds are compared by Chamfer distance against the re-sampling floor
    (consecutive frames of a dataset differ by 26-29 mm on this 80x60 rig; a cloud in a wrong frame or from a
    wrong camera pose is off by decimetres). Measured medians, shake / rotate / pour: global 31 / 37 / 42 mm,
    hand-object 12 / 17 / 21 mm; tactile points 2.5 / 1.3 / 8.8 mm from the recorded ones.
    """
    episode = reader.get_episode(0, READS)
    count = len(episode[keys.STATE])
    seen = {key: np.stack([f[key] for f in frames[:count]]) for key in READS}
    for key in READS:
        assert seen[key].shape == episode[key].shape and seen[key].dtype == episode[key].dtype, key
    state = np.abs(seen[keys.STATE] - episode[keys.STATE])
    # EE position m and rotation vector: up to 6.5 mm and 0.06 measured (pour's tilt turns at ~2 rad/s, and the
    # recording's frames are 4-6 ms after the closed loop's); a wrong frame or camera pose is off by decimetres.
    assert state[:, :3].max() < 0.01 and state[:, 3:6].max() < 0.1
    assert (
        np.percentile(state[:, 6:], 95) < 0.4
    )  # hand joints rad: fingers blocked by the glass settle apart (0.27 in pour)
    chamfer = [
        _chamfer_m(seen[keys.GLOBAL_CLOUD_ZARR][k, :, :3], episode[keys.GLOBAL_CLOUD_ZARR][k, :, :3])
        for k in range(count)
    ]
    assert np.median(chamfer) < 0.06
    chamfer = [
        _chamfer_m(seen[keys.HAND_OBJECT_CLOUD][k], episode[keys.HAND_OBJECT_CLOUD][k]) for k in range(count)
    ]
    assert np.median(chamfer) < 0.035
    # The same frames press the pads, at the same places (mm) and with about the same total force.
    contact, recorded = seen[keys.TACTILE_POINTS_MASK].any(1), episode[keys.TACTILE_POINTS_MASK].any(1)
    assert np.mean(contact == recorded) > 0.9
    distances = [
        cKDTree(episode[keys.TACTILE_POINTS][k][episode[keys.TACTILE_POINTS_MASK][k]])
        .query(seen[keys.TACTILE_POINTS][k][seen[keys.TACTILE_POINTS_MASK][k]])[0]
        .mean()
        for k in np.flatnonzero(contact & recorded)
    ]
    assert np.mean(distances) < 0.015
    force, recorded_force = (
        seen[keys.FORCE_IMAGE][..., 2].sum((1, 2)),
        episode[keys.FORCE_IMAGE][..., 2].sum((1, 2)),
    )
    if recorded_force.std() > 0:
        assert np.corrcoef(force, recorded_force)[0, 1] > 0.7


@pytest.mark.parametrize("task", REPLAY_SEEDS)
def test_a_slower_replay_is_judged_on_its_own_timeline(demos, task: str):
    """Started 1 s late (the robot waits at the demonstration's first target), the replay still succeeds:
    the judge reads the world, not the expert's schedule."""
    seed = REPLAY_SEEDS[task]
    result, _ = replay_demonstration(demos(task, seed), 0, task, seed, delay_s=1.0)
    assert result.success, result


@pytest.mark.parametrize("task", REPLAY_SEEDS)
def test_a_policy_that_holds_still_never_grasps(demos, task: str):
    seed = REPLAY_SEEDS[task]
    reader = demos(task, seed)
    rig, convert = reader.rig(), dataset_conversion(reader)
    arrays = reader.get_episode(0, (keys.TIMESTAMP, keys.ACTION))
    still = DemonstrationReplay(
        arrays[keys.TIMESTAMP],
        np.repeat(arrays[keys.ACTION][:1], len(arrays[keys.ACTION]), 0),
        1.0 / convert.fps,
    )
    result = _episode(
        still,
        make_expert(task),
        rig,
        RobotModel.from_rig(rig),
        convert,
        (keys.STATE,),
        SensorConfig(),
        seed,
        None,
        time_limit=1.0,
    )
    assert (result.success, result.reason) == (False, "never_grasped"), result


@pytest.mark.parametrize("ensembled", [False, True])
def test_chunks_join_without_a_pause(small_rig, ensembled: bool):
    """A demonstration moving the hand at constant speed is executed at constant speed at every control
    tick, across chunk boundaries too (the old executor held still for the last frame of every chunk), and
    as a temporal ensemble of a chunk per frame."""
    rig = read_rig(small_rig)
    convert = ConvertConfig()
    period, speed = 1.0 / convert.fps, np.array([0.02, -0.01, 0.03])  # m/s
    with RigScene(rig, SceneConfig()) as scene:
        judge = HoldExpert(duration_s=3.0)
        judge.setup(scene, np.random.default_rng(0))
        start = np.concatenate(
            [
                pose6_from_matrix(scene.ee_pose(), rig.ee_reference),
                scene.joint_positions()[rig.hand_action_indices],
            ]
        )
        frames_t = np.arange(40) * period
        actions = np.repeat(start[None], 40, axis=0)
        actions[:, :3] += (frames_t[:, None] + period) * speed  # action k: the target at t_k + 1/fps
        replay = DemonstrationReplay(frames_t, actions.astype(np.float32), period)
        stepped: SteppedPolicy = replay
        if ensembled:
            replay.action_steps = 1
            stepped = TemporalEnsemble(replay, 0.01)
        sensors = RigSensors(scene, (), SensorConfig(), np.random.default_rng(1), np.random.default_rng(2))
        controller = PolicyController(
            stepped, judge, sensors, RobotModel.from_rig(rig), convert, (keys.STATE,)
        )
        ticks = np.arange(300) / rig.robot_rate_hz  # 3 s: chunk ends at 0.8, 1.6 and 2.4 s
        positions = np.array([controller.command(t, scene).base_from_ee[:3, 3] for t in ticks])
    np.testing.assert_allclose(positions - positions[0], ticks[:, None] * speed, atol=1e-5)


def test_a_dataset_without_its_conversion_settings_is_refused(demos, monkeypatch):
    reader = demos("shake", REPLAY_SEEDS["shake"])
    for info in reader.episodes:
        monkeypatch.delitem(info.extra, "conversion")
    with pytest.raises(FormatError, match="conversion: missing"):
        dataset_conversion(reader)


def test_the_privileged_pose_is_the_datasets(demos):
    """The closed loop hands the privileged-state policy the object pose and shape its dataset derives for the
    same seed (both from the objects' description the recorder writes); pour records no pose and is refused."""
    seed = REPLAY_SEEDS["shake"]
    reader = demos("shake", seed)
    privileged = (keys.OBJECT_POSE, keys.OBJECT_SHAPE)
    _, replay = replay_demonstration(reader, 0, "shake", seed, observe=privileged, time_limit=0.05)
    expected = {
        keys.OBJECT_POSE: episode_object_poses(reader)[0],
        keys.OBJECT_SHAPE: episode_object_shapes(reader)[0],
    }
    assert replay.frames_seen and all(
        np.array_equal(f[key], expected[key]) for f in replay.frames_seen for key in privileged
    )
    with pytest.raises(ConfigError, match="object_pose"):
        replay_demonstration(
            demos("pour", REPLAY_SEEDS["pour"]), 0, "pour", 0, observe=(keys.OBJECT_POSE,), time_limit=0.05
        )
