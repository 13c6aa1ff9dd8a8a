"""The parts the policies share: MLPs, the max-pooled point-cloud encoder, the diffusion head, the
deterministic re-initialisation, and the batch and output types of the policy interface
(``transdex.models.interface``)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from transdex.models.scheduler import NoiseScheduler, SchedulerConfig
from transdex.models.unet1d import ConditionalUNet1D, TemporalConv, UNet1DConfig

Batch = Mapping[str, torch.Tensor]


@dataclass
class FrameFeatures:
    """What one encoding pass yields per frame; every field has the time axis at dim 1 (cacheable)."""

    tokens: torch.Tensor  # (B, T, K, D) per-frame tokens (TransDex: F_s^(0) then F_c^(0) parts)
    state: torch.Tensor  # (B, T, 22) normalised s


@dataclass
class LossOutput:
    loss: torch.Tensor  # () the weighted total L_t that is optimised
    arm_loss: torch.Tensor  # () L_a, normalised units (0 where there is no arm head)
    hand_loss: torch.Tensor  # () L_h, the diffusion MSE (over all 22 dims without a separate arm head)


@dataclass
class ActionOutput:
    arm_action: torch.Tensor  # (B, pred_T, 6) end-effector pose, dataset units
    hand_action: torch.Tensor  # (B, pred_T, 16) hand joints, rad
    action: torch.Tensor  # (B, pred_T, 22) the concatenation


def reset_parameters(module: nn.Module, generator: torch.Generator | None) -> None:
    """Re-initialise every parameter from ``generator``: torch's default fan-in uniform for linear and conv
    layers, unit / zero norms, N(0, 0.02) for free parameters (tokens, embeddings). A layer of our own that
    owns its init (``TemporalConv``) gets its ``reset_parameters(generator)``."""
    for sub in module.modules():
        if isinstance(sub, TemporalConv):
            sub.reset_parameters(generator)
        elif isinstance(sub, (nn.Linear, nn.Conv1d, nn.Conv2d, nn.ConvTranspose1d)):
            nn.init.kaiming_uniform_(sub.weight, a=math.sqrt(5), generator=generator)
            if sub.bias is not None:
                fan_in = (
                    sub.weight.shape[1] * sub.weight[0, 0].numel()
                )  # as torch computes it, for every type
                bound = 1.0 / math.sqrt(fan_in)
                nn.init.uniform_(sub.bias, -bound, bound, generator=generator)
        elif isinstance(sub, (nn.LayerNorm, nn.GroupNorm)):
            nn.init.ones_(sub.weight)
            nn.init.zeros_(sub.bias)
        else:
            for param in sub._parameters.values():
                if param is not None:
                    nn.init.normal_(param, std=0.02, generator=generator)


def mlp(dims: list[int] | tuple[int, ...], layer_norm: bool = False) -> nn.Sequential:
    """Linear layers of widths dims[0] -> ... -> dims[-1], [LayerNorm +] ReLU between them."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.extend([nn.LayerNorm(b), nn.ReLU()] if layer_norm else [nn.ReLU()])
    return nn.Sequential(*layers)


class PointCloudEncoder(nn.Module):
    """Per-point MLP with LayerNorm, max-pool over points, projection: (B, N, C) -> (B, out_dim).

    TransDex's global cloud encoder ("MLP layers, LayerNorm layers and a maximum pooling layer") and DP3's
    compact encoder (3 -> 64 -> 128 -> 256, max-pool, linear + LayerNorm to 64). With ``mask`` (B, N) bool,
    padded points are left out of the max (an all-padding cloud pools to zeros).
    """

    def __init__(self, in_channels: int, dims: tuple[int, ...], out_dim: int):
        super().__init__()
        layers: list[nn.Module] = []
        for a, b in zip((in_channels, *dims[:-1]), dims):
            layers.extend([nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU()])
        # The last ReLU runs after the pool: max_n relu(h_n) = relu(max_n h_n) (ReLU is monotone), the same
        # bits forward and backward, over (B, C) instead of (B, N, C).
        self.point_mlp = nn.Sequential(*layers[:-1])
        self.projection = nn.Sequential(nn.Linear(dims[-1], out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        h = self.point_mlp(points)  # (B, N, C_last), before the last ReLU
        # max with indices, not amax: its backward scatters into the winners where amax's re-forms a (B, N, C)
        # equality mask, scales and sums it (a third of a cpu training step). A tie (duplicated points) gives
        # max's gradient to one point and splits amax's: the weights' gradient is the same sum, up to rounding.
        if mask is None:
            pooled = h.max(dim=1).values
        else:
            h = h.masked_fill(~mask[..., None], float("-inf"))
            pooled = torch.where(
                mask.any(dim=1, keepdim=True), h.max(dim=1).values, torch.zeros_like(h[:, 0])
            )
        return self.projection(torch.relu(pooled))  # (B, out_dim)


class DiffusionHead(nn.Module):
    """A conditional denoising diffusion head: DDPM-noised training, DDIM sampling of (B, horizon, A)."""

    def __init__(self, unet: UNet1DConfig, scheduler: SchedulerConfig, horizon: int):
        super().__init__()
        self.horizon = horizon
        self.unet = ConditionalUNet1D(unet)
        self.scheduler = NoiseScheduler(scheduler)

    def loss(
        self, x0: torch.Tensor, cond: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """MSE of the network output against eps^k (or a^0) at a random k, for clean x0 (B, horizon, A)."""
        noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        k = self.scheduler.sample_timesteps(x0.shape[0], generator)
        predicted = self.unet(self.scheduler.add_noise(x0, noise, k), k, self.unet.condition(cond))
        return F.mse_loss(predicted, self.scheduler.training_target(x0, noise))

    def sample(self, cond: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """a^K ~ N(0, I) denoised by DDIM to a^0 (B, horizon, A), normalised units."""
        B = cond.shape[0]
        x = torch.randn(
            (B, self.horizon, self.unet.config.input_dim),
            generator=generator,
            device=cond.device,
            dtype=cond.dtype,
        )
        condition = self.unet.condition(cond)  # step-independent FiLM terms, once per chunk
        for k in self.scheduler.inference_timesteps():
            output = self.unet(x, torch.full((B,), k, device=cond.device, dtype=torch.long), condition)
            x = self.scheduler.ddim_step(output, k, x)
        return x
