"""A temporal ensemble of overlapping action chunks (ACT, Zhao et al. 2023), around any stepped policy.

The policy is asked for a chunk at every frame; the action executed for a frame is the weighted mean of what
every chunk still covering it predicted for it, ``w_i = exp(-coefficient * i)`` with ``i = 0`` the oldest
chunk (ACT's and LeRobot's convention: a positive coefficient trusts the older chunks more, 0 weighs them
equally, a negative one favours the newest). Consecutive chunks of a regression head that jumps from frame to
frame are so averaged into one trajectory; the price is a chunk per frame, and stroke-like motions whose phase
differs between samples are damped. ``hand_coefficient`` weighs the hand's targets on their own (default: the
arm's), for an arm that should follow the newest chunks and a hand the older ones, or the reverse. With
``arm_only`` the hand is not averaged: its targets come from one chunk at a time, the chunk of every
``pred_T``-th frame, as they would without the ensemble (a diffusion hand head's samples may differ in a
stroke's phase, which averaging would cancel). Torch-free: a robot-side loop wraps a ``RemotePolicy``
(observation mode) the same way.

Example::

    policy = TemporalEnsemble(Policy(model, action_steps=1), coefficient=0.01)
    # or the arm weighted towards the newest chunks, the hand towards the older ones:
    policy = TemporalEnsemble(Policy(model, action_steps=1), coefficient=-0.5, hand_coefficient=0.2)
    chunk = policy.step(frame)   # every frame; chunk.action[0] is the ensembled action for this frame
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from transdex.policy_api import ActionChunk, SteppedPolicy


class TemporalEnsemble:
    """``policy`` (``action_steps`` 1) stepped every frame, its overlapping chunks averaged per frame."""

    action_steps = 1

    def __init__(
        self,
        policy: SteppedPolicy,
        coefficient: float,
        arm_only: bool = False,
        hand_coefficient: float | None = None,
    ):
        if policy.action_steps != 1:
            raise ValueError(
                f"a temporal ensemble needs a chunk every frame, action_steps {policy.action_steps}"
            )
        if arm_only and hand_coefficient is not None:
            raise ValueError("arm_only runs the hand chunk by chunk: it takes no hand coefficient")
        self.policy, self.coefficient, self.arm_only = policy, coefficient, arm_only
        self.hand_coefficient = coefficient if hand_coefficient is None else hand_coefficient
        self.chunks: deque[ActionChunk] = deque()
        self.hand_chunk: ActionChunk | None = None  # arm_only: the chunk the hand targets come from

    @property
    def seed(self) -> int:
        return self.policy.seed

    @seed.setter
    def seed(self, value: int) -> None:
        self.policy.seed = value

    def reset(self) -> None:
        self.policy.reset()
        self.chunks.clear()
        self.hand_chunk = None

    def step(self, frame: Mapping[str, np.ndarray]) -> ActionChunk:
        newest = self.policy.step(frame)
        assert newest is not None  # action_steps 1: a chunk every frame
        now, horizon = newest.frame_index, len(newest.action)
        while self.chunks and self.chunks[0].frame_index + horizon <= now:
            self.chunks.popleft()  # it covers no frame from now on
        self.chunks.append(newest)
        arm = newest.arm_action.shape[-1]
        action = np.empty_like(newest.action)
        for j in range(horizon):  # frame now + j: every chunk made at frame f covers f .. f + horizon - 1
            covering = [c for c in self.chunks if now + j - c.frame_index < horizon]
            age = np.arange(len(covering))  # oldest first
            rows = np.stack([c.action[now + j - c.frame_index] for c in covering])
            for part, k in ((slice(None, arm), self.coefficient), (slice(arm, None), self.hand_coefficient)):
                weights = np.exp(-k * age)
                action[j, part] = weights @ rows[:, part] / weights.sum()
        if self.arm_only:
            if now % horizon == 0:
                self.hand_chunk = newest
            assert self.hand_chunk is not None  # frame 0 is a multiple of the horizon
            start = now - self.hand_chunk.frame_index  # rows past the hand chunk's end: the newest chunk's
            action[:, arm:] = np.concatenate(
                [self.hand_chunk.hand_action[start:], newest.hand_action[horizon - start :]]
            )
        # replace keeps what a chunk carries besides its actions (a served chunk's times)
        return replace(newest, arm_action=action[:, :arm], hand_action=action[:, arm:], action=action)
