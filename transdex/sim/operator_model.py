"""The teleoperator's signals that would have produced a commanded motion: the inverse of the rig's
glove mapping and mocap calibration, with a glove's and a motion-capture system's imperfections.

Glove: Manus ergonomics channels (deg) from the hand targets; unmapped channels (the DIP flexions of
our 3-joint fingers) follow the PIP flexion with the human coupling DIP ~ 2/3 PIP. Mocap: the wrist
rigid body's pose in the Motive world from the EE target, with marker jitter and occlusions (rows
blank for a burst of frames, as when the operator's body hides the markers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from formats.rig import Rig
from transdex.geometry.transforms import invert_pose, quat_from_matrix, quat_from_rotvec, quat_multiply

DIP_PIP_COUPLING = 2.0 / 3.0  # human finger DIP ~ 2/3 PIP flexion (classic tendon coupling)


@dataclass(frozen=True)
class OperatorNoiseConfig:
    """Noise of the operator signals."""

    glove_noise_deg: float = 0.5  # Manus Quantum sensor noise, order of magnitude
    mocap_position_noise_m: float = 0.0003  # OptiTrack sub-millimetre marker jitter
    mocap_rotation_noise_rad: float = 0.002
    occlusion_rate_hz: float = 0.4  # expected occlusion bursts per second
    occlusion_duration_s: tuple[float, float] = (0.03, 0.25)


def glove_from_hand(
    rig: Rig, hand_q: npt.NDArray[np.float64], config: OperatorNoiseConfig, rng: np.random.Generator
) -> npt.NDArray[np.float64]:
    """Glove channels (F, 20) deg that the rig's mapping turns into ``hand_q`` (F, 16) rad."""
    glove = rig.glove
    hand_q = np.atleast_2d(hand_q)
    joint_order = {name: i for i, name in enumerate(rig.hand_action_joints)}
    channels = np.zeros((hand_q.shape[0], len(glove.channels)))
    for k, joint in enumerate(glove.joints):
        channels[:, glove.channel_index[k]] = (hand_q[:, joint_order[joint]] - glove.offset[k]) / glove.scale[
            k
        ]
    mapped = set(glove.channel_index.tolist())
    for c, name in enumerate(glove.channels):
        if c not in mapped and name.endswith("DIP_Flex"):
            pip = glove.channels.index(name.replace("DIP", "PIP"))
            channels[:, c] = DIP_PIP_COUPLING * channels[:, pip]
    return channels + rng.normal(0.0, config.glove_noise_deg, size=channels.shape)


def mocap_from_ee(
    rig: Rig, base_from_ee: npt.NDArray[np.float64], config: OperatorNoiseConfig, rng: np.random.Generator
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Wrist rigid-body position (F, 3) m and quaternion (F, 4) xyzw in the Motive world, for EE targets
    (F, 4, 4) in the base frame: mocap_from_body = inv(base_from_mocap) . base_from_ee . inv(body_from_ee)."""
    mocap_from_base = invert_pose(rig.mocap.base_from_mocap.matrix())
    ee_from_body = invert_pose(rig.mocap.rigid_body_from_ee.matrix())
    poses = mocap_from_base @ base_from_ee @ ee_from_body
    positions = poses[:, :3, 3] + rng.normal(0.0, config.mocap_position_noise_m, size=(len(poses), 3))
    jitter = quat_from_rotvec(rng.normal(0.0, config.mocap_rotation_noise_rad, size=(len(poses), 3)))
    return positions, quat_multiply(quat_from_matrix(poses[:, :3, :3]), jitter)


def occlusion_mask(
    t_s: npt.NDArray[np.float64], config: OperatorNoiseConfig, rng: np.random.Generator
) -> npt.NDArray[np.bool_]:
    """(N,) True where the rigid body is occluded: Poisson bursts of random duration."""
    duration = float(t_s[-1] - t_s[0]) if t_s.size else 0.0
    count = rng.poisson(config.occlusion_rate_hz * duration)
    starts = rng.uniform(t_s[0], t_s[-1], size=count) if count else np.zeros(0)
    lengths = rng.uniform(*config.occlusion_duration_s, size=count)
    hidden = np.zeros(t_s.size, dtype=bool)
    for start, length in zip(starts, lengths):
        hidden |= (t_s >= start) & (t_s < start + length)
    return hidden
