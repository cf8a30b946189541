"""The Gaussian-prior residual: with a zero U-Net it is the exact posterior ε of N(μ, σ²) data."""

from __future__ import annotations

import numpy as np
import torch

from wavediff.models.diffusion.prior import GaussianPrior
from wavediff.models.diffusion.samplers import make_sampler, sample
from wavediff.models.diffusion.schedule import Schedule


class _Chunks:
    def __init__(self, arrays: list[np.ndarray]):
        self.chunks = [(a, None) for a in arrays]


def test_statistics_and_sampling_recover_the_gaussian() -> None:
    rng = np.random.default_rng(0)
    mu, sd = rng.uniform(-1, 1, (6, 6, 6)), rng.uniform(0.1, 0.5, (6, 6, 6))
    data = [mu + sd * rng.standard_normal((250, 6, 6, 6)) for _ in range(4)]
    prior = GaussianPrior.from_dataset(_Chunks(data), scale=1.0)
    np.testing.assert_allclose(prior.mean[0, 0].numpy(), mu, atol=0.1)
    np.testing.assert_allclose(prior.var[0, 0].numpy() ** 0.5, sd, rtol=0.15)
    schedule = Schedule()
    x = sample(lambda x, t: prior.eps(x, t, schedule), (1, 6, 6, 6), seeds=range(400),
               sampler=make_sampler("ddim", schedule, 30))
    np.testing.assert_allclose(x.mean(0)[0].numpy(), mu, atol=0.12)
    np.testing.assert_allclose(x.std(0)[0].numpy(), sd, atol=0.12)


def test_scale_is_applied() -> None:
    arrays = [np.full((3, 4, 4, 4), 2.0), np.full((3, 4, 4, 4), 4.0)]
    prior = GaussianPrior.from_dataset(_Chunks(arrays), scale=0.5)
    assert torch.allclose(prior.mean, torch.full_like(prior.mean, 1.5), atol=1e-6)
