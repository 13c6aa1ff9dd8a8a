"""Replaying a converted demonstration's own actions through the closed loop.

What a perfect imitator would score: every policy's closed-loop success sits under it (docs/results.md),
and it checks that the action interface carries a demonstration faithfully, from the dataset's ``action``
rows through the closed loop's executor, IK and physics, judged as a policy is.

Example::

    reader = DatasetReader.open("pour.zarr")
    result = replay_demonstration(reader, episode=0, task="pour", seed=3)   # the seed it was recorded with
    print(result.success, result.reason)
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from formats.dataset_zarr import DatasetReader
from transdex import keys
from transdex.evaluation.closed_loop import TIME_LIMIT, EpisodeResult, _episode, dataset_conversion
from transdex.inference import ActionChunk
from transdex.robot.assembly import RobotModel
from transdex.sim.experts.registry import make_expert
from transdex.sim.sensors import SensorConfig


class DemonstrationReplay:
    """Stands in for ``inference.Policy``: each chunk holds the demonstration's own actions at the frames'
    times (linear between its frames). ``delay_s`` starts the demonstration that much late: until then
    the robot is sent to its first action and waits there."""

    def __init__(
        self,
        t_s: npt.NDArray[np.float64],
        actions: npt.NDArray[np.float32],
        period_s: float,
        pred_T: int = 8,
        delay_s: float = 0.0,
    ):
        self.t_s, self.actions, self.period_s, self.delay_s = t_s, actions, period_s, delay_s
        self.pred_T = self.action_steps = pred_T
        self.seed = 0  # the closed loop sets it per episode; a replay draws nothing
        self.frames_seen: list[dict[str, npt.NDArray]] = []
        self.frame_index = -1

    def reset(self) -> None:
        self.frame_index = -1
        self.frames_seen = []

    def step(self, frame: dict[str, npt.NDArray]) -> ActionChunk | None:
        self.frame_index += 1
        self.frames_seen.append(frame)
        if self.frame_index % self.action_steps:
            return None
        times = (self.frame_index + np.arange(self.pred_T)) * self.period_s - self.delay_s
        action = np.stack([np.interp(times, self.t_s, column) for column in self.actions.T], axis=1).astype(
            np.float32
        )
        return ActionChunk(action[:, :6], action[:, 6:], action, self.frame_index)


def replay_demonstration(
    reader: DatasetReader,
    episode: int,
    task: str,
    seed: int,
    delay_s: float = 0.0,
    observe: tuple[str, ...] = (keys.STATE,),
    sensors: SensorConfig = SensorConfig(),
    time_limit: float = TIME_LIMIT,
) -> tuple[EpisodeResult, DemonstrationReplay]:
    """Replay episode ``episode`` of ``reader`` in the closed loop of ``task`` with ``seed`` (the scene the
    demonstration was recorded in), judged as ``evaluate_closed_loop`` judges a policy; ``observe``: the
    observation keys handed to the replay each frame. After its last frame the replay holds its last action."""
    rig, convert = reader.rig(), dataset_conversion(reader)
    arrays = reader.get_episode(episode, (keys.TIMESTAMP, keys.ACTION))
    replay = DemonstrationReplay(
        arrays[keys.TIMESTAMP].astype(np.float64), arrays[keys.ACTION], 1.0 / convert.fps, delay_s=delay_s
    )
    result = _episode(
        replay,
        make_expert(task),
        rig,
        RobotModel.from_rig(rig),
        convert,
        observe,
        sensors,
        seed,
        None,
        time_limit,
    )
    return result, replay
