"""The policy API a robot loop calls: one observation frame in, an action chunk out when one is due.

Example::

    policy = Policy.from_checkpoint("runs/pour/policy.pt", device="cpu")
    policy.reset()
    for frame in robot.frames():          # dict of numpy arrays, one frame, no time axis
        chunk = policy.step(frame)
        if chunk is not None:
            robot.execute(chunk.action)   # (pred_T, 22)

The obs_T window is kept here: at the start of an episode it is padded by repeating the first frame (as
diffusion_policy's sampler pads). Each frame is encoded once, when it arrives, and its per-frame features are
cached; a chunk then costs the fusion and the heads over the cached window. ``cache=False`` re-encodes the
whole window every chunk (the straightforward version the benchmark compares against); both give the same
actions for the same seed.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from formats.errors import ConfigError
from transdex.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from transdex.config import config_from_dict, config_to_dict
from transdex.models.blocks import DiffusionHead, FrameFeatures
from transdex.models.interface import PolicyModel
from transdex.models.normalizer import Normalizer
from transdex.models.quantize import quantize_int8
from transdex.models.registry import build_policy, policy_entry
from transdex.names import PRECISIONS
from transdex.policy_api import ActionChunk

logger = logging.getLogger(__name__)

POLICY_KIND = "policy"  # checkpoint kind: config = {"name": registry name, "policy": config dict}


def save_policy(path: str | Path, name: str, model: PolicyModel, step: int = 0) -> None:
    """Write a policy checkpoint: state_dict (normalizer statistics included) + registry name + config."""
    config = {"name": name, "policy": config_to_dict(model.config)}
    save_checkpoint(
        path, Checkpoint(kind=POLICY_KIND, config=config, state_dict=model.state_dict(), step=step)
    )


def compile_model(model: PolicyModel) -> PolicyModel:
    """Compile ``model``'s networks in place with ``torch.compile`` (inductor: fused C++ kernels, which at batch 1
    cut the per-op overhead: the fast preset 1.36x faster on one thread, 1.06x on two; docs/policies.md,
    "Compiled"). The normalizer and the DDIM loop stay eager; each diffusion head's UNet is compiled. The first
    chunk of each new input shape compiles (1-2 minutes cold for the fast preset here, seconds with inductor's
    cache warm); the actions agree with eager execution to 1e-5."""
    for child in model.children():
        if isinstance(child, DiffusionHead):
            child.unet.compile(dynamic=False)
        elif not isinstance(child, Normalizer):
            child.compile(dynamic=False)
    return model


def load_policy(
    path: str | Path, device: str | torch.device = "cpu", precision: str = "fp32", compile: bool = False
) -> tuple[str, PolicyModel]:
    """(registry name, model in eval mode) from a checkpoint written by ``save_policy`` (weights_only load),
    made ready for inference at ``precision`` (``for_inference``); the checkpoint itself stays fp32."""
    _check_inference(device, precision, compile)  # before loading: a checkpoint is not read for nothing
    checkpoint = load_checkpoint(path, kind=POLICY_KIND, map_location=device)
    name = checkpoint.config["name"]
    config = config_from_dict(policy_entry(name).config_type, checkpoint.config["policy"])
    model = build_policy(name, config)
    model.load_state_dict(checkpoint.state_dict)
    return name, _converted(model.to(device).eval(), precision, compile)


def for_inference(
    model: PolicyModel, device: str | torch.device = "cpu", precision: str = "fp32", compile: bool = False
) -> PolicyModel:
    """``model`` (in eval mode, already on ``device``) at ``precision``: itself for fp32, a quantised copy for
    "int8" (``transdex.models.quantize``; CPU only); ``compile``: ``compile_model`` (fp32 only)."""
    _check_inference(device, precision, compile)
    return _converted(model, precision, compile)


def _check_inference(device: str | torch.device, precision: str, compile: bool) -> None:
    if precision not in PRECISIONS:
        raise ConfigError("precision", f"{precision!r}, expected one of {', '.join(PRECISIONS)}")
    if precision == "int8" and torch.device(device).type != "cpu":
        raise ConfigError("precision", f"int8 runs on the CPU only, not on device {device}")
    if precision == "int8" and compile:
        # Each int8 layer is an opaque kernel to dynamo: graph breaks everywhere and recompilations (measured).
        raise ConfigError("compile", "fp32 only, not with precision int8")


def _converted(model: PolicyModel, precision: str, compile: bool) -> PolicyModel:
    model = quantize_int8(model) if precision == "int8" else model
    return compile_model(model) if compile else model


class Policy:
    """A trained policy stepped one frame at a time; keeps the obs_T window and its encoded features."""

    def __init__(
        self,
        model: PolicyModel,
        device: str | torch.device = "cpu",
        seed: int = 0,
        action_steps: int | None = None,
        cache: bool = True,
    ):
        self.model = model.to(device).eval()
        self.device = torch.device(device)
        self.seed = seed  # the sampling noise restarts from it at every reset
        self.obs_T: int = model.config.obs_T
        self.action_steps = model.config.pred_T if action_steps is None else action_steps  # frames per chunk
        if not 1 <= self.action_steps <= model.config.pred_T:
            raise ValueError(f"action_steps {self.action_steps}, expected 1..pred_T ({model.config.pred_T})")
        self.cache = cache
        self.reset()

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device = "cpu",
        seed: int = 0,
        action_steps: int | None = None,
        cache: bool = True,
        precision: str = "fp32",
        compile: bool = False,
    ) -> Policy:
        name, model = load_policy(path, device, precision, compile)
        logger.info("policy %s loaded from %s (%s)", name, path, precision)
        return cls(model, device, seed, action_steps, cache)

    def reset(self) -> None:
        """Start a new episode: empty window, sampling noise restarted from the seed."""
        self.generator = torch.Generator(self.device).manual_seed(self.seed)
        self.frames: deque[dict[str, torch.Tensor]] = deque(maxlen=self.obs_T)  # raw frames (uncached mode)
        self.features: deque[FrameFeatures] = deque(maxlen=self.obs_T)  # (1, 1, ...) each
        self.first: Any = None  # the episode's first frame (or its features): the window's padding
        self.frame_index = -1

    def frame_tensors(self, frame: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        """One frame (no time axis) -> (1, 1, ...) tensors on the device; floats as float32, masks stay bool."""
        out = {}
        for key, value in frame.items():
            array = np.asarray(value)
            tensor = torch.from_numpy(
                array if array.dtype == np.bool_ else array.astype(np.float32, copy=False)
            )
            out[key] = tensor.to(self.device)[None, None]
        return out

    def _window(self, items: deque[Any]) -> list[Any]:
        return [self.first] * (self.obs_T - len(items)) + list(items)

    @torch.inference_mode()
    def step(self, frame: Mapping[str, np.ndarray]) -> ActionChunk | None:
        """Feed one observation frame; returns a chunk on the first frame and then every action_steps frames."""
        self.frame_index += 1
        due = self.frame_index % self.action_steps == 0
        tensors = self.frame_tensors(frame)
        if self.cache:
            features = self.model.encode_frames(tensors)  # one frame of encoding
            self.first = features if self.first is None else self.first
            self.features.append(features)
            if not due:
                return None
            window = self._window(self.features)
            features = FrameFeatures(
                tokens=torch.cat([f.tokens for f in window], dim=1),
                state=torch.cat([f.state for f in window], dim=1),
            )  # (1, obs_T, ...)
        else:
            self.first = tensors if self.first is None else self.first
            self.frames.append(tensors)
            if not due:
                return None
            window = self._window(self.frames)
            obs = {key: torch.cat([f[key] for f in window], dim=1) for key in tensors}  # (1, obs_T, ...)
            features = self.model.encode_frames(obs)  # the whole window, re-encoded
        out = self.model.predict_from_features(features, self.generator)
        return ActionChunk(
            arm_action=out.arm_action[0].cpu().numpy(),
            hand_action=out.hand_action[0].cpu().numpy(),
            action=out.action[0].cpu().numpy(),
            frame_index=self.frame_index,
        )
