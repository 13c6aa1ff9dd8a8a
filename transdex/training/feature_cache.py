"""Per-frame features of a policy's frozen encoders, computed once per dataset frame instead of per sample.

A frozen encoder (TransDex's pre-trained hand-object encoder) gives every frame the same feature at every
training step, and each frame appears in obs_T windows of every epoch: encoding it once saves most of a
step's cost (docs/training.md). The policy names which inputs are frozen (``frozen_features``: observation key
-> feature key) and encodes them (``encode_frozen``); here their arrays are replaced by the features, which
``PolicyWindows`` then gathers like any other key and the policy reads in place of the observation.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

logger = logging.getLogger(__name__)


@torch.no_grad()
def cache_frozen_features(
    model: nn.Module, arrays: Mapping[str, Any], batch_size: int, device: torch.device | str = "cpu"
) -> dict[str, Any]:
    """``arrays`` with each frozen input (T_total, ...) replaced by its feature array (T_total, F) float32."""
    out = dict(arrays)
    was_training = model.training
    model.eval()
    for key, feature_key in model.frozen_features().items():
        frames = arrays[key]
        chunks = [
            model.encode_frozen(
                key,
                torch.from_numpy(np.asarray(frames[first : first + batch_size], dtype=np.float32)).to(device),
            )
            .cpu()
            .numpy()
            for first in range(0, len(frames), batch_size)
        ]
        out[feature_key] = np.concatenate(chunks).astype(np.float32, copy=False)
        del out[key]
        logger.info(
            "encoded %d frames of %s once (frozen) -> %s %s",
            len(frames),
            key,
            feature_key,
            out[feature_key].shape,
        )
    model.train(was_training)
    return out
