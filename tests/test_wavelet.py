"""Wavelet pyramid against PyWavelets, exactness of the Laplacian inverse, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import pywt
import torch

from wavediff.models.representation import wavelet


@pytest.mark.parametrize("n,levels,expected", [(256, 3, [256, 136, 76, 46]), (128, 3, [128, 72, 44, 30]),
                                               (64, 3, [64, 40, 28, 22])])
def test_sizes(n: int, levels: int, expected: list[int]) -> None:
    assert wavelet.pyramid_sizes(n, levels) == expected


def test_sizes_of_real_decomposition() -> None:
    pyr = wavelet.decompose(torch.zeros(1, 1, 64, 64, 64), 3)
    assert [pyr.coarse.shape[-1]] + [d.shape[-1] for d in reversed(pyr.details)] == [22, 28, 40, 64]


def test_analysis_matches_pywt() -> None:
    x = np.random.default_rng(0).standard_normal((30, 30, 30))
    ref = pywt.dwtn(x, "bior6.8", mode="zero")["aaa"]
    out = wavelet.analysis(torch.from_numpy(x)[None, None])[0, 0].numpy()
    assert out.shape == ref.shape
    np.testing.assert_allclose(out, ref, atol=1e-5)


def test_synthesis_matches_pywt() -> None:
    c = np.random.default_rng(1).standard_normal((22, 22, 22))
    ref = pywt.idwtn({"aaa": c}, "bior6.8", mode="zero")
    out = wavelet.synthesis(torch.from_numpy(c)[None, None], ref.shape)[0, 0].numpy()
    np.testing.assert_allclose(out, ref, atol=1e-5)


def test_exact_reconstruction_float32_batched() -> None:
    x = torch.randn(2, 1, 48, 48, 48)
    pyr = wavelet.decompose(x, 3)
    rec = wavelet.reconstruct(pyr.coarse, pyr.details, pyr.sizes)
    assert (rec - x).abs().max() < 1e-5


def test_dropping_details_changes_but_keeps_shape() -> None:
    x = torch.randn(1, 1, 40, 40, 40)
    pyr = wavelet.decompose(x, 2)
    rec = wavelet.reconstruct(pyr.coarse, {1: pyr.details[1]}, pyr.sizes)
    assert rec.shape == x.shape and (rec - x).abs().max() > 1e-2


def test_gradients_flow() -> None:
    x = torch.randn(1, 1, 32, 32, 32, requires_grad=True)
    c, d = wavelet.coarse_detail(x, 2)
    (c.square().sum() + d.square().sum()).backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_compact_keeps_only_the_coarse_pair() -> None:
    """Pyramid.compact is the reconstruction from C and D_{J-1} alone, the volume a model represents."""
    x = torch.randn(1, 1, 32, 32, 32, dtype=torch.float64)
    pyr = wavelet.decompose(x, 2)
    expected = wavelet.reconstruct(pyr.coarse, {1: pyr.details[1]}, pyr.sizes)
    torch.testing.assert_close(pyr.compact(), expected)
    assert not torch.allclose(pyr.compact(), x)  # D_0 is dropped
    one = wavelet.decompose(x, 1)
    torch.testing.assert_close(one.compact(), x, rtol=1e-6, atol=1e-6)  # J=1: the pair is everything
