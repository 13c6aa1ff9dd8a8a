"""The checks a converted dataset's arrays allow, per episode: its cameras' images and the per-camera
clouds are gone, so extrinsics and tactile-vs-vision need the session; device offsets (glove and mocap
against the actions), contact, the hand-object cloud and the frame clock remain."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formats.dataset_zarr import DatasetReader
from formats.rig import rig_from_document
from transdex import keys
from transdex.check.config import CheckConfig
from transdex.check.observation import hand_object_finding, no_contact_finding
from transdex.check.report import EpisodeReport, Finding
from transdex.check.timing import lag_by_correlation, lag_finding
from transdex.geometry.transforms import pose_matrix


def check_dataset_episodes(path: Path, config: CheckConfig) -> tuple[list[EpisodeReport], float]:
    """One report per episode of the dataset at ``path``, and the seconds of recording they hold."""
    reader = DatasetReader.open(path)
    rig = rig_from_document(reader.rig_document, path)
    hand_columns = [rig.hand_action_joints.index(j) for j in rig.glove.joints]
    episodes, recording = [], 0.0
    for index, info in enumerate(reader.episodes):
        data = reader.get_episode(index)
        t = data[keys.TIMESTAMP]
        step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        recording += float(t[-1] - t[0]) + step
        action_t = t + step  # an action is the command held at the next frame (docs/formats/dataset.md)
        findings = []
        glove = np.where(data[keys.GLOVE_VALID][:, None], data[keys.GLOVE], np.nan)
        lag, peak = lag_by_correlation(
            action_t,
            data[keys.HAND_ACTION][:, hand_columns],
            t,
            rig.glove.joint_positions(glove),
            config.max_lag_ms / 1000,
        )
        findings.append(lag_finding("glove", "vs hand actions", lag, peak, peak, config))
        mocap = np.where(data[keys.MOCAP_VALID][:, None], data[keys.MOCAP], np.nan)
        poses = rig.mocap.base_from_mocap.matrix() @ pose_matrix(mocap[:, :3], mocap[:, 3:])
        ee = (poses @ rig.mocap.rigid_body_from_ee.matrix())[:, :3, 3]
        lag, peak = lag_by_correlation(
            action_t, data[keys.ARM_ACTION][:, :3], t, ee, config.max_lag_ms / 1000
        )
        findings.append(lag_finding("mocap", "vs arm actions", lag, peak, peak, config))
        findings.append(no_contact_finding(data[keys.TACTILE_POINTS_MASK].any(axis=1), config))
        # FPS repeats points when the crop held fewer than it samples: distinct points are what was there.
        findings.append(
            hand_object_finding(
                [len(np.unique(c, axis=0)) for c in data[keys.HAND_OBJECT_CLOUD_VISION]], config
            )
        )
        steps = np.diff(t)
        dropped = float((np.maximum(np.round(steps / step) - 1, 0)).sum() / max(t.size, 1))
        findings.append(
            Finding(
                "streams",
                "dataset clock",
                "dropped_fraction",
                dropped,
                config.max_dropped_fraction,
                dropped > config.max_dropped_fraction,
                {"frames": int(t.size)},
            )
        )
        episodes.append(EpisodeReport(f"{index} ({info.source_session})", "dataset episode", findings))
    return episodes, recording
