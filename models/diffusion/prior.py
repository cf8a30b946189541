"""Gaussian-prior residual for the ε-model: ε_θ(x_t, t) = k(t)·(x_t − √ᾱ_t·μ) + G(x_t, t, z).

With k(t) = √(1−ᾱ_t) / (ᾱ_t·σ² + 1 − ᾱ_t), the first term is the exact posterior-mean ε of a data set
x₀ ~ N(μ, diag σ²) (μ, σ² per voxel, measured on the training set), so the U-Net G — whose output
convolution starts at zero — only learns what the data has beyond that Gaussian. Why: an ε-model's x̂₀
error is its ε error times √((1−ᾱ)/ᾱ), about 150× at t = 999, so an under-trained network sends the
first sampling steps far outside the data; with the residual, the untrained model already samples the
Gaussian approximation (the mean shape plus correlated-free noise) and training refines it. It is still
ε-prediction with the ε-MSE loss; the ``paper`` preset does not use it (``Preset.gaussian_prior``).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from wavediff.models.diffusion.schedule import Schedule


class GaussianPrior(nn.Module):
    def __init__(self, size: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(1, 1, size, size, size))
        self.register_buffer("var", torch.ones(1, 1, size, size, size))

    @classmethod
    def from_dataset(cls, ds, scale: float, max_shapes: int = 2000) -> GaussianPrior:
        """Per-voxel mean and variance of the scaled coarse volumes (Welford over the chunks)."""
        n, mean, m2 = 0, None, None
        for coarse, _ in ds.chunks:
            for k in range(len(coarse)):
                x = np.asarray(coarse[k], dtype=np.float64) * scale
                n += 1
                if mean is None:
                    mean, m2 = np.zeros_like(x), np.zeros_like(x)
                d = x - mean
                mean += d / n
                m2 += d * (x - mean)
                if n >= max_shapes:
                    break
        prior = cls(mean.shape[-1])
        prior.mean.copy_(torch.from_numpy(mean)[None, None])
        prior.var.copy_(torch.from_numpy(np.maximum(m2 / max(n - 1, 1), 1e-6))[None, None])
        return prior

    def eps(self, x_t: torch.Tensor, t: torch.Tensor, schedule: Schedule) -> torch.Tensor:
        a = schedule.abar(t, x_t)
        return (1 - a).sqrt() * (x_t - a.sqrt() * self.mean) / (a * self.var + 1 - a)
