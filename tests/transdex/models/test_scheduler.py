import math

import pytest
import torch

from formats.errors import ConfigError
from transdex.models.scheduler import NoiseScheduler, SchedulerConfig, cosine_betas


def closed_form_alpha_bar(k: int, K: int) -> float:
    # Nichol & Dhariwal eq. 17: alpha_bar(t) = f(t) / f(0), f(t) = cos^2((t / K + s) / (1 + s) * pi / 2)
    def f(t: int) -> float:
        return math.cos((t / K + 0.008) / 1.008 * math.pi / 2) ** 2

    return f(k + 1) / f(0)


def test_cosine_schedule_matches_closed_form():
    K = 100
    scheduler = NoiseScheduler(SchedulerConfig(num_train_timesteps=K))
    betas = cosine_betas(K)
    uncapped = int((betas < 0.999).sum())
    for k in range(uncapped):
        assert scheduler.alphas_cumprod[k].item() == pytest.approx(closed_form_alpha_bar(k, K), rel=1e-5)
    assert betas.max().item() <= 0.999


def test_add_noise_has_the_marginal_of_q():
    scheduler = NoiseScheduler(SchedulerConfig())
    g = torch.Generator().manual_seed(0)
    x0 = torch.tensor([0.7, -0.3])
    for k in (0, 30, 99):
        noise = torch.randn(200_000, 2, generator=g)
        xk = scheduler.add_noise(x0.expand(200_000, 2), noise, torch.full((200_000,), k))
        alpha_bar = scheduler.alphas_cumprod[k].item()
        torch.testing.assert_close(xk.mean(0), math.sqrt(alpha_bar) * x0, atol=6e-3, rtol=0)
        torch.testing.assert_close(xk.var(0), torch.full((2,), 1 - alpha_bar), atol=1e-2, rtol=1e-2)


def test_true_noise_recovers_x0():
    scheduler = NoiseScheduler(SchedulerConfig(prediction_type="epsilon"))
    g = torch.Generator().manual_seed(1)
    x0, noise = torch.randn(5, 8, 16, generator=g), torch.randn(5, 8, 16, generator=g)
    k = torch.tensor([0, 10, 50, 80, 99])
    xk = scheduler.add_noise(x0, noise, k)
    torch.testing.assert_close(scheduler.predict_original_sample(noise, k, xk), x0, atol=2e-4, rtol=1e-4)


def test_ddim_step_is_the_closed_form_update():
    config = SchedulerConfig(prediction_type="epsilon", clip_sample=False)
    scheduler = NoiseScheduler(config)
    g = torch.Generator().manual_seed(2)
    xk, eps = (
        torch.randn(3, 8, 4, generator=g, dtype=torch.float64),
        torch.randn(3, 8, 4, generator=g, dtype=torch.float64),
    )
    k, prev = 50, 40  # 100 train / 10 inference steps: stride 10
    a, a_prev = scheduler.alphas_cumprod[k].double(), scheduler.alphas_cumprod[prev].double()
    x0 = (xk - (1 - a).sqrt() * eps) / a.sqrt()
    expected = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps  # Song et al. eq. 12, sigma = 0
    torch.testing.assert_close(scheduler.ddim_step(eps, k, xk), expected)


def test_ddim_with_an_oracle_lands_on_x0():
    scheduler = NoiseScheduler(SchedulerConfig(prediction_type="sample"))
    g = torch.Generator().manual_seed(3)
    x0 = torch.rand(2, 8, 16, generator=g) * 2 - 1
    x = torch.randn(2, 8, 16, generator=g)
    for k in scheduler.inference_timesteps():
        x = scheduler.ddim_step(x0, k, x)
    torch.testing.assert_close(x, x0)
    assert scheduler.inference_timesteps() == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]


def test_clip_sample_bounds_the_predicted_x0():
    scheduler = NoiseScheduler(SchedulerConfig(prediction_type="sample", clip_sample=True))
    x = torch.zeros(1, 8, 2)
    out = scheduler.ddim_step(
        torch.full((1, 8, 2), 5.0), 0, x
    )  # last step: alpha_bar_prev = 1, x_prev = x0_hat
    assert out.max().item() == pytest.approx(1.0)


def test_rejects_more_inference_than_training_steps():
    with pytest.raises(ConfigError, match="num_inference_steps"):
        SchedulerConfig(num_train_timesteps=10, num_inference_steps=20)
