"""The policy interface, declared once (as LeRobot's ``PreTrainedConfig`` / ``PreTrainedPolicy``).

Every registered policy (``registry.POLICIES``) has a frozen config dataclass that is a ``PolicyConfig`` and a
network, an ``nn.Module``, that is a ``PolicyModel``. The trainer, the dataset windows, the inference loop and
the evaluations read a policy only through these names.

The window of one sample, around its current frame t (``training.sampler``):

- ``obs_T``: observed frames, t - obs_T + 1 .. t.
- ``horizon``: action targets per sample, the frames the action head predicts, from t - ``action_offset`` on.
- ``pred_T``: actions executed per chunk, from t on: predicted actions ``action_offset`` ..
  ``action_offset + pred_T - 1`` of the horizon. TransDex predicts exactly these (horizon = pred_T, offset 0);
  the DP3 family predicts a longer horizon from the first observed frame on (offset obs_T - 1) and executes
  pred_T of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import torch

from transdex.models.blocks import ActionOutput, Batch, FrameFeatures, LossOutput


@runtime_checkable
class PolicyConfig(Protocol):
    """What the trainer, the windows and the inference loop read from a policy's config (fields or properties)."""

    obs_T: int  # observed frames per sample, ending at the current frame
    horizon: int  # action targets per sample: the frames the action head predicts
    pred_T: int  # actions executed per chunk, from the current frame on (<= horizon - action_offset)
    action_offset: int  # index in the horizon of the first executed action (the current frame)
    state_dim: int  # width of the state s and of the action: arm_dim + hand_dim
    arm_dim: int  # the end-effector pose's share of the action (its first columns)
    hand_dim: int  # the hand joints' share of the action (its last columns)

    @property
    def observation_keys(self) -> tuple[str, ...]:
        """The dataset keys the network reads, sorted (docs/policies.md)."""
        ...


@runtime_checkable
class PolicyModel(Protocol):
    """A policy network (also an ``nn.Module``); batches hold (B, obs_T, ...) observations per
    ``config.observation_keys`` and (B, horizon, ...) targets."""

    @property
    def config(self) -> PolicyConfig: ...

    def set_normalizer(self, stats: Mapping[str, Mapping[str, object]]) -> None:
        """Fit the normalizer from dataset statistics {key: {min, max, mean, std, ...}}."""
        ...

    def compute_loss(self, batch: Batch, generator: torch.Generator | None = None) -> LossOutput:
        """The training loss of a batch of windows."""
        ...

    def encode_frames(self, obs: Batch) -> FrameFeatures:
        """Observations (B, T, ...) -> per-frame features; frames are encoded independently (cacheable)."""
        ...

    def predict_from_features(
        self, features: FrameFeatures, generator: torch.Generator | None = None
    ) -> ActionOutput:
        """An encoded obs_T window -> the pred_T executed actions (B, pred_T, ...), dataset units."""
        ...

    def predict_action(self, obs: Batch, generator: torch.Generator | None = None) -> ActionOutput:
        """``predict_from_features(encode_frames(obs))``."""
        ...

    def frozen_features(self) -> dict[str, str]:
        """{observation key: feature key} of inputs whose encoder is frozen (``training.feature_cache``)."""
        ...

    def encode_frozen(self, key: str, values: torch.Tensor) -> torch.Tensor:
        """Frames (N, ...) of a ``frozen_features`` key -> their features (N, F)."""
        ...
