"""A closed-loop rollout as a Rerun recording: what the policy saw and did, frame by frame.

The rollout's frames hold the dataset's keys (clouds, tactile points, force image, state, joint
positions, the executed actions), so it is drawn like a dataset episode (``episode_view``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import numpy.typing as npt

from formats.rig import Rig
from transdex import keys
from transdex.robot.assembly import RobotModel
from transdex.viz.blueprints import episode_blueprint
from transdex.viz.episode_view import log_clouds, log_episode_series, log_tactile
from transdex.viz.recording import open_recording, recording_id, time_columns
from transdex.viz.robot import log_robot_motion, log_robot_shapes, log_world

logger = logging.getLogger(__name__)


def write_rollout_view(
    data: dict[str, npt.NDArray], rig: Rig, out_rrd: str | Path, identity: str, meshes: bool = True
) -> Path:
    """Write the rollout ``data`` (key -> (F, ...) per frame, ``timestamp`` in s) to ``out_rrd``; returns it.

    ``identity`` (e.g. seed and outcome) makes the recording id, so the same rollout gives the same id.
    """
    frames = len(data[keys.TIMESTAMP])
    indexes = time_columns(np.arange(frames), data[keys.TIMESTAMP])
    model = RobotModel.from_rig(rig)
    out_rrd = Path(out_rrd)
    with open_recording(
        out_rrd,
        recording_id("rollout", rig.name, identity),
        episode_blueprint([pad.name for pad in rig.tactile.pads], with_policy=False),
    ):
        log_world()
        log_robot_shapes(model, meshes)
        log_clouds(data, indexes)
        log_tactile(data, rig, indexes)
        log_robot_motion(model, data[keys.JOINT_POSITIONS], indexes)
        log_episode_series(data, rig, indexes)
    logger.info("rollout view: %d frames -> %s", frames, out_rrd)
    return out_rrd
