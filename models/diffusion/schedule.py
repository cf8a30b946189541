"""Gaussian diffusion (T=1000, linear β 1e-4→0.02, ε-prediction, MSE) and per-sample noise.

The samplers in :mod:`models.samplers` take the network as a callable ``eps(x_t, t) -> ε̂`` and know
nothing of wavelets. Noise is drawn from one ``torch.Generator`` per sample, so sample k with seed s
is the same whether it is sampled alone or inside a batch.

Every draw is made on the CPU and then moved to the networks' device: a CUDA generator's stream differs
from the CPU's, so the same seed would name another shape on a GPU (diffusers advises CPU generators for
the same reason), and the ``meta`` device has no generator at all. The cost is one copy of a 46³ volume
per sample and step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TypeAlias

import numpy as np
import torch


class Schedule:
    """β_t and ᾱ_t in float64 (numpy), with helpers that return batch-shaped torch tensors."""

    def __init__(self, timesteps: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02):
        self.T = timesteps
        self.betas = np.linspace(beta_start, beta_end, timesteps, dtype=np.float64)
        self.alphas_cumprod = np.cumprod(1.0 - self.betas)
        self._abar_on: dict[torch.device, torch.Tensor] = {}  # ᾱ (float64) per device, for tensor t

    def abar(self, t: torch.Tensor | Sequence[int] | int, like: torch.Tensor) -> torch.Tensor:
        """ᾱ_t broadcast to ``like`` (t = −1 means ᾱ = 1: the clean data). A tensor ``t`` is looked up on its
        own device (no copy to the host and back, which would sync a GPU and cannot run on ``meta``)."""
        if isinstance(t, torch.Tensor):
            table = self._abar_on.get(t.device)
            if table is None:
                wide = torch.float32 if t.device.type == "mps" else torch.float64  # MPS has no float64
                table = self._abar_on[t.device] = torch.as_tensor(self.alphas_cumprod, dtype=wide,
                                                                  device=t.device)
            t_long = t.reshape(-1).long()
            a_t = torch.where(t_long >= 0, table[t_long.clamp(min=0)], 1.0).to(like.device, like.dtype)
        else:
            t_arr = np.atleast_1d(np.asarray(t, dtype=np.int64))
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


def make_generators(seeds: Sequence[int]) -> list[torch.Generator]:
    """One CPU generator per seed: the noise a seed names is the same on every device (module docstring)."""
    gens = []
    for s in seeds:
        g = torch.Generator(device="cpu")
        g.manual_seed(int(s))
        gens.append(g)
    return gens


Generators: TypeAlias = torch.Generator | Sequence[torch.Generator]


def cpu_draws(generator: Generators | None, n: int,
              draw: Callable[[torch.Generator | None, int], torch.Tensor]) -> torch.Tensor:
    """n rows of random numbers on the CPU (every draw of the diffusion code passes here): ``draw(g, k)``
    makes k rows from one generator, called once for the batch, or once per row k with generator k where
    there is one per sample (a sample's draws then depend on its own seed alone)."""
    if isinstance(generator, torch.Generator) or generator is None:
        return draw(generator, n)
    if len(generator) != n:
        raise ValueError(f"{len(generator)} generators for a batch of {n}")
    return torch.cat([draw(g, 1) for g in generator])


def _on(g: torch.Generator | None) -> torch.device:
    return g.device if g is not None else torch.device("cpu")


def _normal(shape: Sequence[int]) -> Callable[[torch.Generator | None, int], torch.Tensor]:
    """A :func:`cpu_draws` draw of k rows of standard normal noise shaped ``shape``."""
    return lambda g, k: torch.randn((k, *shape), generator=g, device=_on(g))


def cpu_noise(gens: Sequence[torch.Generator], shape: Sequence[int]) -> torch.Tensor:
    """(len(gens), *shape) float32 standard normal noise on the CPU, row k drawn only from generator k."""
    return cpu_draws(gens, len(gens), _normal(shape))


def per_sample_noise(gens: Sequence[torch.Generator], shape: Sequence[int], device: str | torch.device = "cpu",
                     dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """:func:`cpu_noise` moved to ``device`` as ``dtype``."""
    return cpu_noise(gens, shape).to(device=device, dtype=dtype)


def draw_timesteps(generator: Generators | None, n: int, T: int, device: str | torch.device) -> torch.Tensor:
    """n uniform timesteps in [0, T), drawn on the CPU (one generator, or one per sample), moved to ``device``."""
    return cpu_draws(generator, n, lambda g, k: torch.randint(0, T, (k,), generator=g, device=_on(g))).to(device)


def draw_normal(generator: Generators | None, like: torch.Tensor) -> torch.Tensor:
    """Standard normal noise shaped as ``like``, drawn on the CPU, moved to ``like``'s device and dtype."""
    noise = cpu_draws(generator, like.shape[0], _normal(tuple(like.shape[1:])))
    return noise.to(device=like.device, dtype=like.dtype)


def draw_uniform(generator: Generators | None, n: int, device: str | torch.device) -> torch.Tensor:
    """n uniform numbers in [0, 1) (latent dropout), drawn on the CPU, moved to ``device``."""
    return cpu_draws(generator, n, lambda g, k: torch.rand(k, generator=g, device=_on(g))).to(device)


def training_loss(eps_model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], x0: torch.Tensor,
                  schedule: Schedule, generator: Generators | None = None,
                  t_weights: torch.Tensor | None = None) -> torch.Tensor:
    """ε-prediction MSE at uniformly sampled t (the authors' effective weighting), the one loss that
    training and shape-guided refinement both minimise.

    ``generator`` is one generator for the batch, or one per sample (data-parallel training: a sample's
    draws then depend on its own seed, not on which process holds it). ``t_weights`` (length T) weighs each
    sample's MSE by its t (:meth:`Schedule.loss_weights`). The model is called after t and ε are drawn, so
    draws it makes from ``generator`` (latent dropout) follow them.
    """
    t = draw_timesteps(generator, x0.shape[0], schedule.T, x0.device)
    noise = draw_normal(generator, x0)
    x_t = schedule.q_sample(x0, t, noise)
    per_sample = ((eps_model(x_t, t) - noise) ** 2).mean(dim=tuple(range(1, x0.dim())))
    if t_weights is not None:
        per_sample = per_sample * t_weights[t]
    return per_sample.mean()
