"""The 1-D conditional UNet that denoises an action chunk, conditioned by FiLM on the observation and step k.

Diffusion Policy's design (Chi et al.): the chunk (B, pred_T, A) is convolved along time; every residual
block scales and shifts its features by a (gamma, beta) pair computed from [step embedding, condition].
The condition's share of each FiLM pair does not depend on the step, so ``condition`` computes it once per
chunk and every denoising step reuses it (training and sampling share this path).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from formats.errors import ConfigError


@dataclass(frozen=True)
class UNet1DConfig:
    input_dim: int = 16  # A: action dimensions per step (16 hand joints for the hand head)
    cond_dim: int = 450  # C: global condition width (pooled fused feature + flattened state)
    down_dims: tuple[int, ...] = (256, 512, 1024)  # authors' setting for the hand head
    step_embed_dim: int = 256  # authors' setting
    kernel_size: int = 5  # Diffusion Policy's default
    num_groups: int = 8  # GroupNorm groups; divides every down dim

    def __post_init__(self) -> None:
        if not self.down_dims:
            raise ConfigError("down_dims", "empty, expected at least one level")
        bad = [d for d in self.down_dims if d % self.num_groups]
        if bad:
            raise ConfigError("down_dims", f"{bad[0]} not divisible by num_groups {self.num_groups}")
        if self.kernel_size % 2 == 0:
            raise ConfigError("kernel_size", f"{self.kernel_size}, expected odd (same-length convolution)")
        if self.step_embed_dim % 2:
            raise ConfigError("step_embed_dim", f"{self.step_embed_dim}, expected even (sin and cos halves)")

    @property
    def horizon_multiple(self) -> int:
        """pred_T must be a multiple of this: the chunk is halved once per level but the last."""
        return 2 ** (len(self.down_dims) - 1)


def sinusoidal_embedding(timesteps: torch.Tensor, dim: int) -> torch.Tensor:
    """(B,) diffusion steps k -> (B, dim) [sin(k w_i), cos(k w_i)], w_i geometric from 1 to 1/10000."""
    half = dim // 2
    freqs = torch.exp(
        -math.log(10000.0) * torch.arange(half, device=timesteps.device, dtype=torch.float32) / (half - 1)
    )
    angles = timesteps.float()[:, None] * freqs[None, :]  # (B, half)
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class TemporalConv(nn.Module):
    """A same-length 1-D convolution (B, C_in, T) -> (B, C_out, T), computed as unfold + one matmul.

    At batch 1 and T <= 16 the convolution is a read of its weights: oneDNN's conv1d streams them at
    2-3 GB/s on this CPU, a linear over the unfolded input at ~12 GB/s (measured: docs/policies.md). The
    weight is stored (C_out, K, C_in) so that the taps within T - 1 of the centre form a strided matrix
    (no copy); the others only ever meet zero padding (at T = 2 and K = 5, 2 of 5 taps) and are skipped.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int):
        super().__init__()
        self.kernel_size = kernel_size
        self.weight = nn.Parameter(torch.empty(out_channels, kernel_size, in_channels))
        self.bias = nn.Parameter(torch.empty(out_channels))
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """torch's default conv init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)) with fan_in = K * C_in, for weight and bias."""
        bound = 1.0 / math.sqrt(self.weight.shape[1] * self.weight.shape[2])
        nn.init.uniform_(self.weight, -bound, bound, generator=generator)
        nn.init.uniform_(self.bias, -bound, bound, generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, _, T = x.shape
        if x.requires_grad:
            x = ContiguousGradient.apply(x)
        cols, reach = temporal_columns(x, self.kernel_size)
        pad = self.kernel_size // 2
        weight = self.weight[:, pad - reach : pad + reach + 1].flatten(1)  # (C_out, taps * C_in), a view
        return F.linear(cols, weight, self.bias).reshape(B, T, -1).transpose(1, 2)  # (B, C_out, T)


class ContiguousGradient(torch.autograd.Function):
    """The identity, whose backward hands the gradient on contiguous.

    The columns' backward leaves the input's gradient in their (B, T, C) layout; the Mish before (ConvBlock)
    saved its input in (B, C, T), and torch's Mish backward over two layouts takes a scalar loop, 11x slower
    at (32, 256, 4) than over one (measured: a fifth of the UNet's training step).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return grad.contiguous()


def temporal_columns(x: torch.Tensor, kernel_size: int) -> tuple[torch.Tensor, int]:
    """(B, C_in, T) -> the same-length convolution's input columns (B*T, taps * C_in) and their reach:
    only taps with |offset| <= reach = min(K // 2, T - 1) can touch the sequence, taps = 2 reach + 1."""
    B, C, T = x.shape
    reach = min(kernel_size // 2, T - 1)
    taps = 2 * reach + 1
    padded = F.pad(x, (reach, reach)).transpose(1, 2)  # (B, T + 2 reach, C_in)
    return padded.unfold(1, taps, 1).transpose(2, 3).reshape(B * T, taps * C), reach


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish over (B, channels, T)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, num_groups: int):
        super().__init__()
        self.conv = TemporalConv(in_channels, out_channels, kernel_size)
        self.norm = nn.GroupNorm(num_groups, out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.mish(self.norm(self.conv(x)))


class FiLMResidualBlock(nn.Module):
    """Two ConvBlocks with FiLM between them: h = gamma * conv1(x) + beta, out = conv2(h) + skip(x)."""

    def __init__(self, in_channels: int, out_channels: int, config: UNet1DConfig):
        super().__init__()
        self.out_channels = out_channels
        self.conv1 = ConvBlock(in_channels, out_channels, config.kernel_size, config.num_groups)
        self.conv2 = ConvBlock(out_channels, out_channels, config.kernel_size, config.num_groups)
        # FiLM from Mish([step embedding, condition]); split into its two halves so the condition's
        # share (cond_film) is computed once per chunk. The bias sits in the step half.
        self.step_film = nn.Linear(config.step_embed_dim, 2 * out_channels)
        self.cond_film = nn.Linear(config.cond_dim, 2 * out_channels, bias=False)
        self.skip = (
            TemporalConv(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        )

    def forward(self, x: torch.Tensor, step: torch.Tensor, cond_film: torch.Tensor) -> torch.Tensor:
        film = (self.step_film(step) + cond_film).unsqueeze(-1)  # (B, 2 C_out, 1)
        gamma, beta = film.chunk(2, dim=1)
        h = gamma * self.conv1(x) + beta
        return self.conv2(h) + self.skip(x)


@dataclass
class UNetCondition:
    """The step-independent FiLM terms of every residual block, in the order the UNet visits them."""

    films: list[torch.Tensor]  # each (B, 2 C_out)


class ConditionalUNet1D(nn.Module):
    """eps_theta(a^k, k, cond) (or x0_theta): (B, pred_T, A) -> (B, pred_T, A)."""

    def __init__(self, config: UNet1DConfig):
        super().__init__()
        self.config = config
        d = config.step_embed_dim
        self.step_encoder = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        dims = (config.input_dim, *config.down_dims)
        levels = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(levels):
            last = i == len(levels) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        FiLMResidualBlock(c_in, c_out, config),
                        FiLMResidualBlock(c_out, c_out, config),
                        nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1),
                    ]
                )
            )
        c_mid = config.down_dims[-1]
        self.mid = nn.ModuleList(
            [FiLMResidualBlock(c_mid, c_mid, config), FiLMResidualBlock(c_mid, c_mid, config)]
        )
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(
            levels[1:]
        ):  # the first level's skip is not used (as in Diffusion Policy)
            self.up.append(
                nn.ModuleList(
                    [
                        FiLMResidualBlock(2 * c_out, c_in, config),
                        FiLMResidualBlock(c_in, c_in, config),
                        nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                    ]
                )
            )
        c0 = config.down_dims[0]
        self.final = nn.Sequential(
            ConvBlock(c0, c0, config.kernel_size, config.num_groups), TemporalConv(c0, config.input_dim, 1)
        )

    def _blocks(self) -> list[FiLMResidualBlock]:
        blocks = [b for level in self.down for b in level[:2]] + list(self.mid)
        return blocks + [b for level in self.up for b in level[:2]]

    def condition(self, cond: torch.Tensor) -> UNetCondition:
        """(B, C) global condition -> the FiLM terms every denoising step of this chunk reuses."""
        if cond.shape[-1] != self.config.cond_dim:
            raise ValueError(f"condition width {cond.shape[-1]}, expected cond_dim {self.config.cond_dim}")
        mished = F.mish(cond)
        return UNetCondition([block.cond_film(mished) for block in self._blocks()])

    def forward(
        self, sample: torch.Tensor, timesteps: torch.Tensor, condition: UNetCondition
    ) -> torch.Tensor:
        """sample (B, pred_T, A), timesteps (B,) int, condition from ``condition`` -> (B, pred_T, A)."""
        if sample.shape[1] % self.config.horizon_multiple:
            raise ValueError(
                f"pred_T {sample.shape[1]}, expected a multiple of {self.config.horizon_multiple}"
            )
        step = F.mish(
            self.step_encoder(sinusoidal_embedding(timesteps, self.config.step_embed_dim))
        )  # (B, d)
        films = iter(condition.films)
        x = sample.transpose(1, 2)  # (B, A, pred_T)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, step, next(films)), step, next(films))
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, step, next(films))
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)  # (B, 2 C, T_level)
            x = block2(block1(x, step, next(films)), step, next(films))
            x = upsample(x)
        return self.final(x).transpose(1, 2)  # (B, pred_T, A)
