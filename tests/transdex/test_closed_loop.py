"""Closed-loop evaluation (transdex/evaluation/closed_loop.py) in the real simulated rig."""

from __future__ import annotations

import numpy as np
import pytest
from factories import write_small_rig

from formats.dataset_zarr import DatasetReader
from formats.errors import ConfigError, FormatError
from transdex import keys
from transdex.evaluation.closed_loop import ClosedLoopConfig, _episode, dataset_conversion, wilson_interval
from transdex.inference import ActionChunk
from transdex.pipeline.config import ConvertConfig
from transdex.pipeline.convert import convert_sessions
from transdex.robot.assembly import RobotModel
from transdex.sim.experts.registry import make_expert
from transdex.sim.recorder import RecordConfig, record_session
from transdex.sim.sensors import SensorConfig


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


class ReplayPolicy:
    """Stands in for ``inference.Policy``: returns the demonstration's own actions, looked up by time."""

    def __init__(self, t_s: np.ndarray, actions: np.ndarray, period_s: float, pred_T: int = 8):
        self.t_s, self.actions, self.period_s, self.pred_T = t_s, actions, period_s, pred_T
        self.action_steps, self.seed = pred_T, 0
        self.frames_seen: list[dict[str, np.ndarray]] = []

    def reset(self) -> None:
        self.frame_index = -1

    def step(self, frame: dict[str, np.ndarray]) -> ActionChunk | None:
        self.frame_index += 1
        self.frames_seen.append(frame)
        if self.frame_index % self.action_steps:
            return None
        times = (self.frame_index + np.arange(self.pred_T)) * self.period_s
        action = np.stack([np.interp(times, self.t_s, column) for column in self.actions.T], axis=1).astype(np.float32)
        return ActionChunk(action[:, :6], action[:, 6:], action, self.frame_index)


@pytest.fixture(scope="module")
def shake_demo(tmp_path_factory: pytest.TempPathFactory):
    """A scripted shake demonstration (seed 3) recorded with the small-camera rig and converted."""
    root = tmp_path_factory.mktemp("demo")
    rig = write_small_rig(root / "rig.yaml")
    summary = record_session("shake", root / "shake-seed3", 3, RecordConfig(camera_rate_hz=10.0), rig)
    assert summary.outcome.success
    convert_sessions([root / "shake-seed3"], root / "shake.zarr", None, ConvertConfig())
    return DatasetReader.open(root / "shake.zarr")


def test_the_demonstrations_own_actions_succeed_in_closed_loop(shake_demo: DatasetReader):
    """Replaying the recorded actions through the closed loop (actions -> IK -> physics, judged by the
    expert) repeats the demonstration's success: the action conversion and timing are right."""
    rig, convert = shake_demo.rig(), dataset_conversion(shake_demo)
    episode = shake_demo.get_episode(0)
    replay = ReplayPolicy(episode[keys.TIMESTAMP], episode[keys.ACTION], 1.0 / convert.fps)
    reads = (keys.GLOBAL_CLOUD_ZARR, keys.HAND_OBJECT_CLOUD, keys.STATE, keys.TACTILE_POINTS_MASK, keys.FORCE_IMAGE)
    result = _episode(replay, make_expert("shake"), rig, RobotModel.from_rig(rig), convert, reads, SensorConfig(), 3, None)
    assert result.success, result
    assert result.reason == "shaken" and result.chunks == -(-len(replay.frames_seen) // 8)
    # The observations are built as conversion builds them: the same keys, shapes and dtypes.
    for key in reads:
        assert replay.frames_seen[0][key].shape == shake_demo.shape_meta[key].shape
        assert replay.frames_seen[0][key].dtype == shake_demo.data[key].dtype
    # The policy sees the grasp: the pads press on the flask in the middle of the episode as in the recording.
    pressed = np.mean([f[keys.TACTILE_POINTS_MASK].any() for f in replay.frames_seen])
    recorded = episode[keys.TACTILE_POINTS_MASK].any(axis=1).mean()
    assert abs(pressed - recorded) < 0.15


def test_a_dataset_without_its_conversion_settings_is_refused(shake_demo: DatasetReader, monkeypatch):
    for info in shake_demo.episodes:
        monkeypatch.delitem(info.extra, "conversion")
    with pytest.raises(FormatError, match="conversion: missing"):
        dataset_conversion(shake_demo)
