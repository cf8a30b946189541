"""A TSDF volume upsampled by an integer factor through its interpolating cubic spline.

Marching cubes on a 64³ grid interpolates the field linearly along each edge: thin parts come out faceted
and, where two surfaces are within a voxel (an armchair's cushion seams), merged or split by the grid. The
interpolating cubic spline of the same samples is the smooth field those samples determine; meshing it on a
grid ``factor`` times finer shows that field's surface (``volume_to_mesh(..., upsample=factor)``).

:func:`cubic_upsample` equals ``scipy.ndimage.zoom(volume, ((n-1)·f+1)/n, order=3, mode="mirror",
grid_mode=False)`` to float32 rounding (``tests/test_meshing.py``); it is written out here because ``zoom``
evaluates the 64 taps of every output voxel, 2.3–3.6 s at 64³ → 190³ on 2 cores, where the spline's
integer-factor phases are 4-tap filters along each axis in turn (0.08–0.2 s), and because meshing needs only
the block of the grid around the surface (``lo``, ``hi``).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def _bspline_taps(t: float) -> tuple[float, float, float, float]:
    """Cubic B-spline weights of the coefficients at offsets -1, 0, 1, 2 for a point at fraction ``t``."""
    return ((1 - t) ** 3 / 6, (3 * t**3 - 6 * t**2 + 4) / 6, (-3 * t**3 + 3 * t**2 + 3 * t + 1) / 6, t**3 / 6)


Index3 = tuple[int, int, int]


def cubic_upsample(volume: np.ndarray, factor: int, bounded: bool = False,
                   lo: Index3 | None = None, hi: Index3 | None = None) -> np.ndarray:
    """(n, n, n) samples on ``linspace(-1, 1, n)`` → ((n-1)·factor+1)³ samples of their interpolating cubic
    spline on ``linspace(-1, 1, (n-1)·factor+1)`` (every ``factor``-th sample is an input sample), float32.

    ``lo``/``hi``: only the block between input samples ``lo`` and ``hi`` (inclusive, per axis), as cut from
    the whole result; the spline is still the whole grid's. ``bounded`` holds each sample inside the range of
    the input samples of the smallest cell, face or edge of the grid it lies in: a spline overshoots next to
    a step (the TSDF's ±clip plateaus), and a cell whose corners all lie outside must not gain a surface."""
    if factor < 1:
        raise ValueError(f"upsampling factor must be at least 1, not {factor}")
    vol = np.asarray(volume, dtype=np.float32)
    first: Index3 = lo if lo is not None else (0, 0, 0)
    last: Index3 = hi if hi is not None else (vol.shape[0] - 1, vol.shape[1] - 1, vol.shape[2] - 1)
    if factor == 1:
        return vol[first[0]:last[0] + 1, first[1]:last[1] + 1, first[2]:last[2] + 1]
    coef = ndimage.spline_filter(vol, order=3, mode="mirror", output=np.float32)
    # Mirror boundary (scipy's "mirror"): c[-1] = c[1], c[n] = c[n-2], c[n+1] = c[n-3]; then the taps of the
    # block only, coefficients lo-1 .. hi+2 per axis.
    up = np.pad(coef, [(1, 2)] * 3, mode="reflect")[first[0]:last[0] + 4, first[1]:last[1] + 4, first[2]:last[2] + 4]
    for axis in range(vol.ndim):
        up = _upsample_axis(up, axis, factor)
    return _hold_in_range(up, vol, factor, first, last) if bounded else np.ascontiguousarray(up)


def _upsample_axis(padded: np.ndarray, axis: int, factor: int) -> np.ndarray:
    """Evaluate the spline along ``axis`` from coefficients padded there by 1 before and 2 after."""
    padded = np.moveaxis(padded, axis, 0)
    cells = padded.shape[0] - 4
    out = np.empty((cells * factor + 1, *padded.shape[1:]), np.float32)
    for phase in range(factor):
        w = _bspline_taps(phase / factor)
        m = cells + 1 if phase == 0 else cells  # points at fraction `phase` of each cell (and the last sample)
        out[phase::factor] = (w[0] * padded[0:m] + w[1] * padded[1:m + 1] + w[2] * padded[2:m + 2]
                              + w[3] * padded[3:m + 3])
    return np.moveaxis(out, 0, axis)


def _hold_in_range(up: np.ndarray, vol: np.ndarray, factor: int, lo: Index3, hi: Index3) -> np.ndarray:
    """Clip each fine sample to the min / max of the input samples of the grid element it lies in: per axis
    the one sample it sits on, or the two it lies between (separable, so a min of mins along each axis)."""
    low = high = vol[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1]
    for axis in range(3):
        i = np.arange((hi[axis] - lo[axis]) * factor + 1)
        a = i // factor
        b = np.minimum(a + (i % factor > 0), hi[axis] - lo[axis])
        low = np.minimum(np.take(low, a, axis), np.take(low, b, axis))
        high = np.maximum(np.take(high, a, axis), np.take(high, b, axis))
    return np.clip(up, low, high, out=np.ascontiguousarray(up))
