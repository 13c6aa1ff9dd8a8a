"""What a control loop steps, in a module without torch: the action chunk and the stepped-policy interface.

``transdex.inference.Policy`` (in-process) and ``transdex.client.RemotePolicy`` (through ``transdex serve``)
both follow ``SteppedPolicy``, so the closed-loop evaluation drives either; a robot-side client imports this
module and the client alone, never torch.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt


@dataclass
class ActionChunk:
    """Actions to execute from the current frame on, dataset units."""

    arm_action: npt.NDArray[np.float32]  # (pred_T, 6) end-effector pose: position m + rotation vector
    hand_action: npt.NDArray[np.float32]  # (pred_T, 16) hand joints, rad
    action: npt.NDArray[np.float32]  # (pred_T, 22)
    frame_index: int  # frames seen in this episode when it was computed, minus one


class SteppedPolicy(Protocol):
    """One observation frame in, a chunk out when one is due (the first frame, then every action_steps)."""

    seed: int  # the sampling noise restarts from it at every reset
    action_steps: int

    def reset(self) -> None: ...

    def step(self, frame: Mapping[str, np.ndarray]) -> ActionChunk | None: ...
