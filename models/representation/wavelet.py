"""Laplacian wavelet pyramid in torch (batched, CPU/CUDA, differentiable).

Analysis is the separable low-pass of a biorthogonal wavelet (``bior6.8`` by default, filters from
PyWavelets) with zero padding and stride 2, so lengths go ⌊(N+L−1)/2⌋: 256→136→76→46. The detail
of level j is one channel, D_j = ll_j − crop(synth(ll_{j+1})), as in the authors' code; the
inverse ll_j = crop(synth(ll_{j+1})) + D_j is therefore exact for any filter. Written with conv3d
(one axis at a time) rather than pytorch_wavelets: that package is not on PyPI in a maintained form
and we only need the low-pass branch.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pywt
import torch
import torch.nn.functional as F


@lru_cache(maxsize=8)
def _filters(wavelet: str) -> tuple[np.ndarray, np.ndarray]:
    w = pywt.Wavelet(wavelet)
    return np.asarray(w.dec_lo, dtype=np.float64), np.asarray(w.rec_lo, dtype=np.float64)


def coeff_len(n: int, wavelet: str = "bior6.8") -> int:
    """Length of one analysis step with zero padding (``pywt.dwt_coeff_len(n, L, 'zero')``)."""
    return (n + len(_filters(wavelet)[0]) - 1) // 2


def pyramid_sizes(n: int, levels: int, wavelet: str = "bior6.8") -> list[int]:
    """Side lengths [N, ll_1, ..., ll_J]; e.g. 256, J=3 → [256, 136, 76, 46]."""
    sizes = [n]
    for _ in range(levels):
        sizes.append(coeff_len(sizes[-1], wavelet))
    return sizes


def _axis_kernel(filt: np.ndarray, axis: int, like: torch.Tensor) -> torch.Tensor:
    shape = [1, 1, 1, 1, 1]
    shape[2 + axis] = len(filt)
    return torch.as_tensor(filt, dtype=like.dtype, device=like.device).reshape(shape)


def _analysis_axis(x: torch.Tensor, dec_lo: np.ndarray, axis: int) -> torch.Tensor:
    # pywt 'zero' mode: out[i] = Σ_j h[j]·x[2i+1−j] over the zero-extended signal. conv3d is a
    # correlation, so flip h; pad L−1 zeros on both sides and start at offset 1.
    L = len(dec_lo)
    k = _axis_kernel(dec_lo[::-1].copy(), axis, x)
    pad = [0, 0, 0, 0, 0, 0]
    pad[2 * (2 - axis)] = L - 1
    pad[2 * (2 - axis) + 1] = L - 1
    xp = F.pad(x, pad)
    xp = xp.narrow(2 + axis, 1, xp.shape[2 + axis] - 1)
    stride = [1, 1, 1]
    stride[axis] = 2
    return F.conv3d(xp, k, stride=stride)


def _synthesis_axis(c: torch.Tensor, rec_lo: np.ndarray, axis: int, out_len: int) -> torch.Tensor:
    # pywt idwt 'zero' mode: upsample by 2, convolve with g, keep samples L−2 … L−2+out_len. The
    # transposed conv's padding drops the L−2 samples at each end itself, so nothing outside the kept
    # range is computed (0.63 against 1.28 s for a batch of two 256³ volumes).
    L = len(rec_lo)
    k = _axis_kernel(rec_lo, axis, c)
    stride = [1, 1, 1]
    stride[axis] = 2
    padding = [0, 0, 0]
    padding[axis] = L - 2
    y = F.conv_transpose3d(c, k, stride=stride, padding=padding)
    return y if y.shape[2 + axis] == out_len else y.narrow(2 + axis, 0, out_len)


def analysis(x: torch.Tensor, wavelet: str = "bior6.8") -> torch.Tensor:
    """One separable low-pass step: (B,1,N,N,N) → (B,1,M,M,M) with M = ⌊(N+L−1)/2⌋."""
    dec_lo, _ = _filters(wavelet)
    for axis in range(3):
        x = _analysis_axis(x, dec_lo, axis)
    return x


def synthesis(c: torch.Tensor, out_shape: tuple[int, int, int], wavelet: str = "bior6.8") -> torch.Tensor:
    """Low-pass synthesis (inverse of :func:`analysis` with zero high-passes), cropped to ``out_shape``."""
    _, rec_lo = _filters(wavelet)
    for axis in range(3):
        n_full = 2 * c.shape[2 + axis] - len(rec_lo) + 2
        c = _synthesis_axis(c, rec_lo, axis, min(out_shape[axis], n_full))
    return c


@dataclass
class Pyramid:
    """``coarse`` = ll_J; ``details[j]`` = D_j for j = 0..J−1 (``None`` where dropped)."""

    coarse: torch.Tensor
    details: list[torch.Tensor | None]
    sizes: list[int]

    @property
    def levels(self) -> int:
        return len(self.details)

    def compact(self, wavelet: str = "bior6.8") -> torch.Tensor:
        """The volume of the paper's compact pair alone (C and D_{J−1}, finer details as zeros): the shape as
        a model of this representation holds it, with no network involved."""
        j = self.levels - 1
        return reconstruct(self.coarse, {j: self.details[j]}, self.sizes, wavelet)


def decompose(x: torch.Tensor, levels: int, wavelet: str = "bior6.8") -> Pyramid:
    """Full Laplacian pyramid of a batch of volumes (B,1,N,N,N)."""
    if x.dim() != 5:
        raise ValueError(f"expected (B,1,N,N,N), got {tuple(x.shape)}")
    lls = [x]
    for _ in range(levels):
        lls.append(analysis(lls[-1], wavelet))
    details: list[torch.Tensor | None] = []
    for j in range(levels):
        up = synthesis(lls[j + 1], tuple(lls[j].shape[2:]), wavelet)
        details.append(lls[j] - up)
    return Pyramid(coarse=lls[-1], details=details, sizes=[t.shape[-1] for t in lls])


def reconstruct(
    coarse: torch.Tensor,
    details: dict[int, torch.Tensor] | list[torch.Tensor | None],
    sizes: list[int],
    wavelet: str = "bior6.8",
) -> torch.Tensor:
    """Invert the pyramid from ll_J and any subset of details (missing ones are zeros)."""
    if isinstance(details, list):
        details = {j: d for j, d in enumerate(details) if d is not None}
    levels = len(sizes) - 1
    ll = coarse
    for j in range(levels - 1, -1, -1):
        ll = synthesis(ll, (sizes[j],) * 3, wavelet)
        if j in details:
            ll = ll + details[j]
    return ll


def coarse_detail(x: torch.Tensor, levels: int, wavelet: str = "bior6.8") -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's compact pair: C = ll_J and D = D_{J−1} (the training targets)."""
    pyr = decompose(x, levels, wavelet)
    return pyr.coarse, pyr.details[levels - 1]
