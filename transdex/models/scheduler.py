"""The diffusion noise schedule: DDPM forward noising for training, deterministic DDIM steps for sampling.

Notation (Ho et al. 2020; Song et al. 2021): beta_k the per-step noise, alpha_bar_k = prod_{i<=k} (1 - beta_i),
q(x_k | x_0) = N(sqrt(alpha_bar_k) x_0, (1 - alpha_bar_k) I). The paper's L_h noises a_h^0 as
sqrt(alpha_bar_k) a_h^0 + sqrt(1 - alpha_bar_k) eps^k (its bar-alpha_k and bar-beta_k).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from formats.errors import ConfigError


@dataclass(frozen=True)
class SchedulerConfig:
    num_train_timesteps: int = 100  # authors' setting: 100 training steps
    num_inference_steps: int = 10  # authors' setting: 10 DDIM steps
    beta_schedule: Literal["squaredcos_cap_v2", "linear"] = "squaredcos_cap_v2"  # authors' setting
    beta_start: float = 1e-4  # linear schedule only
    beta_end: float = 2e-2  # linear schedule only
    clip_sample: bool = True  # authors' setting: predicted x_0 clipped to the normalised range
    clip_sample_range: float = 1.0  # actions are min-max normalised to [-1, 1]
    prediction_type: Literal["epsilon", "sample"] = "sample"  # authors' setting: the network predicts x_0
    set_alpha_to_one: bool = True  # the last DDIM step lands on alpha_bar = 1 (a clean sample)

    def __post_init__(self) -> None:
        if self.num_train_timesteps < 1:
            raise ConfigError("num_train_timesteps", f"{self.num_train_timesteps}, expected >= 1")
        if not 1 <= self.num_inference_steps <= self.num_train_timesteps:
            raise ConfigError(
                "num_inference_steps",
                f"{self.num_inference_steps}, expected 1..num_train_timesteps ({self.num_train_timesteps})",
            )
        if self.beta_schedule not in ("squaredcos_cap_v2", "linear"):
            raise ConfigError(
                "beta_schedule", f"{self.beta_schedule!r}, expected 'squaredcos_cap_v2' or 'linear'"
            )
        if self.prediction_type not in ("epsilon", "sample"):
            raise ConfigError("prediction_type", f"{self.prediction_type!r}, expected 'epsilon' or 'sample'")


def cosine_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """(K,) float64 betas of the squared-cosine schedule (Nichol & Dhariwal 2021, s = 0.008), capped at max_beta."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [
        min(1.0 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta)
        for i in range(num_steps)
    ]
    return torch.tensor(betas, dtype=torch.float64)


class NoiseScheduler(nn.Module):
    """DDPM noising q(x_k | x_0) and DDIM sampling (eta = 0 by default) over one fixed schedule.

    The schedule lives in non-persistent buffers: it follows ``.to(device)`` but is rebuilt from the
    config, never loaded from a checkpoint.
    """

    def __init__(self, config: SchedulerConfig):
        super().__init__()
        self.config = config
        if config.beta_schedule == "squaredcos_cap_v2":
            betas = cosine_betas(config.num_train_timesteps)
        else:
            betas = torch.linspace(
                config.beta_start, config.beta_end, config.num_train_timesteps, dtype=torch.float64
            )
        alphas_cumprod = torch.cumprod(1.0 - betas, dim=0)
        self.register_buffer("betas", betas.float(), persistent=False)
        self.register_buffer("alphas_cumprod", alphas_cumprod.float(), persistent=False)
        self.final_alpha_cumprod = 1.0 if config.set_alpha_to_one else float(alphas_cumprod[0])

    def sample_timesteps(self, batch: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """(B,) int64 diffusion steps k drawn uniformly from 0..K-1."""
        device = self.alphas_cumprod.device
        return torch.randint(0, self.config.num_train_timesteps, (batch,), generator=generator, device=device)

    def _alpha_bar(self, timesteps: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        # (B,) -> (B, 1, ..., 1), broadcastable against x of shape (B, ...)
        return self.alphas_cumprod[timesteps].to(like.dtype).reshape(-1, *([1] * (like.dim() - 1)))

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """x_k = sqrt(alpha_bar_k) x_0 + sqrt(1 - alpha_bar_k) eps, for x0 and noise (B, ...) and k (B,)."""
        alpha_bar = self._alpha_bar(timesteps, x0)
        return alpha_bar.sqrt() * x0 + (1.0 - alpha_bar).sqrt() * noise

    def training_target(self, x0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """What the network is trained to output: eps (epsilon) or x_0 (sample)."""
        return noise if self.config.prediction_type == "epsilon" else x0

    def predict_original_sample(
        self, model_output: torch.Tensor, timesteps: torch.Tensor, sample: torch.Tensor
    ) -> torch.Tensor:
        """x_0 implied by the network output at x_k: (x_k - sqrt(1 - alpha_bar_k) eps) / sqrt(alpha_bar_k) or the output."""
        if self.config.prediction_type == "sample":
            return model_output
        alpha_bar = self._alpha_bar(timesteps, sample)
        return (sample - (1.0 - alpha_bar).sqrt() * model_output) / alpha_bar.sqrt()

    def inference_timesteps(self) -> list[int]:
        """The K_inf DDIM steps, largest first, evenly spaced ("leading" spacing): ratio * (K_inf-1 .. 0)."""
        ratio = self.config.num_train_timesteps // self.config.num_inference_steps
        return [i * ratio for i in reversed(range(self.config.num_inference_steps))]

    def ddim_step(
        self,
        model_output: torch.Tensor,
        timestep: int,
        sample: torch.Tensor,
        eta: float = 0.0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """One DDIM update x_k -> x_{k-ratio} (Song et al. eq. 12); eta = 0 is deterministic.

        x_prev = sqrt(alpha_bar_prev) x0_hat + sqrt(1 - alpha_bar_prev - sigma^2) eps_hat + sigma z, with x0_hat
        clipped when configured and eps_hat recomputed from the clipped x0_hat.
        """
        ratio = self.config.num_train_timesteps // self.config.num_inference_steps
        prev = timestep - ratio
        alpha_bar = float(self.alphas_cumprod[timestep])
        alpha_bar_prev = float(self.alphas_cumprod[prev]) if prev >= 0 else self.final_alpha_cumprod
        if self.config.prediction_type == "sample":
            x0 = model_output
        else:
            x0 = (sample - math.sqrt(1.0 - alpha_bar) * model_output) / math.sqrt(alpha_bar)
        if self.config.clip_sample:
            x0 = x0.clamp(-self.config.clip_sample_range, self.config.clip_sample_range)
        eps = (sample - math.sqrt(alpha_bar) * x0) / math.sqrt(1.0 - alpha_bar)
        variance = (1.0 - alpha_bar_prev) / (1.0 - alpha_bar) * (1.0 - alpha_bar / alpha_bar_prev)
        sigma = eta * math.sqrt(max(variance, 0.0))
        prev_sample = (
            math.sqrt(alpha_bar_prev) * x0 + math.sqrt(max(1.0 - alpha_bar_prev - sigma**2, 0.0)) * eps
        )
        if sigma > 0.0:
            noise = torch.randn(sample.shape, generator=generator, device=sample.device, dtype=sample.dtype)
            prev_sample = prev_sample + sigma * noise
        return prev_sample
