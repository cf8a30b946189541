"""Gaussian diffusion (T=1000, linear β 1e-4→0.02, ε-prediction, MSE) and per-sample noise.

The samplers in :mod:`models.samplers` take the network as a callable ``eps(x_t, t) -> ε̂`` and know
nothing of wavelets. Noise is drawn from one ``torch.Generator`` per sample, so sample k with seed s
is the same whether it is sampled alone or inside a batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch


class Schedule:
    """β_t and ᾱ_t in float64 (numpy), with helpers that return batch-shaped torch tensors."""

    def __init__(self, timesteps: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02):
        self.T = timesteps
        self.betas = np.linspace(beta_start, beta_end, timesteps, dtype=np.float64)
        self.alphas_cumprod = np.cumprod(1.0 - self.betas)

    def abar(self, t: torch.Tensor | Sequence[int] | int, like: torch.Tensor) -> torch.Tensor:
        """ᾱ_t broadcast to ``like`` (t = −1 means ᾱ = 1: the clean data)."""
        t_arr = np.atleast_1d(np.asarray(t.cpu() if isinstance(t, torch.Tensor) else t, dtype=np.int64))
        a = np.where(t_arr >= 0, self.alphas_cumprod[np.clip(t_arr, 0, None)], 1.0)
        a_t = torch.as_tensor(a, dtype=like.dtype, device=like.device)
        if a_t.numel() == 1:
            a_t = a_t.expand(like.shape[0])
        return a_t.reshape(-1, *([1] * (like.dim() - 1)))

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x_t = √ᾱ_t x₀ + √(1−ᾱ_t) ε."""
        a = self.abar(t, x0)
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def q_step(self, x: torch.Tensor, t_from: int, t_to: int, noise: torch.Tensor) -> torch.Tensor:
        """Re-noise from t_from to a later t_to: q(x_{t_to} | x_{t_from}) (RePaint harmonisation)."""
        ratio = self.abar(t_to, x) / self.abar(t_from, x)
        return ratio.sqrt() * x + (1 - ratio).sqrt() * noise

    def loss_weights(self, high_t_weight: float = 1.0) -> np.ndarray:
        """Per-t weights of the ε-MSE: clip(1/SNR_t, 1, γ), normalised to mean 1 over t.

        ε-MSE / SNR is the x₀ error, so this is the ε loss where x_t still shows the shape and the x₀ loss,
        capped at γ, where it does not: the steps where a shape code can matter weigh up to γ× more.
        γ = 1 gives the paper's uniform ε-MSE.
        """
        if high_t_weight < 1:
            raise ValueError("high_t_weight must be >= 1")
        snr = self.alphas_cumprod / (1.0 - self.alphas_cumprod)
        w = np.clip(1.0 / snr, 1.0, high_t_weight)
        return w / w.mean()

    def predict_x0(self, x_t: torch.Tensor, t: int | torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        a = self.abar(t, x_t)
        return (x_t - (1 - a).sqrt() * eps) / a.sqrt()

    def ddim_move(self, x: torch.Tensor, t_from: int, t_to: int, eps: torch.Tensor) -> torch.Tensor:
        """Deterministic DDIM (η = 0) from t_from to any t_to, up or down: x̂₀ from ε̂, then re-noised
        with the same ε̂ (DDIM inversion, and harmonisation's deterministic back-up step)."""
        a_to = self.abar(t_to, x)
        return a_to.sqrt() * self.predict_x0(x, t_from, eps) + (1 - a_to).sqrt() * eps


def make_generators(seeds: Sequence[int], device: str | torch.device = "cpu") -> list[torch.Generator]:
    gens = []
    for s in seeds:
        g = torch.Generator(device=device)
        g.manual_seed(int(s))
        gens.append(g)
    return gens


def per_sample_noise(gens: Sequence[torch.Generator], shape: Sequence[int], device: str | torch.device = "cpu",
                     dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """(len(gens), *shape) standard normal noise, row k drawn only from generator k."""
    return torch.stack([torch.randn(tuple(shape), generator=g, device=device, dtype=dtype) for g in gens])


def training_loss(eps_model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x0: torch.Tensor,
                  schedule: Schedule, generator: torch.Generator | None = None,
                  t_weights: torch.Tensor | None = None) -> torch.Tensor:
    """ε-prediction MSE at uniformly sampled t (the authors' effective weighting), the one loss that
    training and shape-guided refinement both minimise.

    ``t_weights`` (length T) weighs each sample's MSE by its t (:meth:`Schedule.loss_weights`). The model
    is called after t and ε are drawn, so draws it makes from ``generator`` (latent dropout) follow them.
    """
    t = torch.randint(0, schedule.T, (x0.shape[0],), generator=generator, device=x0.device)
    noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
    x_t = schedule.q_sample(x0, t, noise)
    per_sample = ((eps_model(x_t, t) - noise) ** 2).mean(dim=tuple(range(1, x0.dim())))
    if t_weights is not None:
        per_sample = per_sample * t_weights[t]
    return per_sample.mean()
