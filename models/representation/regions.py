"""Regions of a shape, as axis-aligned boxes in the normalised frame, mapped into the coarse volume.

Mapping (measured, not assumed): one analysis step of the zero-padded bior6.8 low-pass centres the
response of input sample i at output index k = (i + 8) / 2 (the filter is 18 taps, so its centre lies
(18 − 2) / 2 = 8 samples in). Over J levels this inverts to i = 2^J·k − 8·(2^J − 1), and the grid
index i of ``linspace(-1, 1, N)`` is at x = 2i/(N − 1) − 1. A coarse voxel belongs to the region when
its centre maps inside a box; a soft margin ramps the mask linearly to 0 over ``margin`` outside.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wavediff.models.errors import InvalidRegion

FILTER_CENTRE = 8  # (len(bior6.8 dec_lo) − 2) / 2


@dataclass(frozen=True)
class Box:
    min: tuple[float, float, float]
    max: tuple[float, float, float]


def parse_region(boxes: Sequence[dict | Box]) -> list[Box]:
    """Validate boxes: three coordinates each, min < max per axis, inside [-1, 1]³, at least one."""
    if not boxes:
        raise InvalidRegion("a region needs at least one box")
    out = []
    for b in boxes:
        lo, hi = (b.min, b.max) if isinstance(b, Box) else (b.get("min"), b.get("max"))
        try:
            lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidRegion(f"box corners must be numbers: {b}") from exc
        if lo_a.shape != (3,) or hi_a.shape != (3,) or not (np.isfinite(lo_a).all() and np.isfinite(hi_a).all()):
            raise InvalidRegion(f"a box needs finite 3-D 'min' and 'max': {b}")
        if (lo_a >= hi_a).any():
            raise InvalidRegion(f"empty box (min must be < max on every axis): {b}")
        if (lo_a < -1 - 1e-9).any() or (hi_a > 1 + 1e-9).any():
            raise InvalidRegion(f"box outside the normalised frame [-1, 1]^3: {b}")
        out.append(Box(tuple(lo_a), tuple(hi_a)))
    return out


def coarse_positions(coarse_size: int, resolution: int, levels: int) -> np.ndarray:
    """Normalised-frame coordinate of each coarse index (the same on every axis)."""
    k = np.arange(coarse_size, dtype=float)
    i = (2**levels) * k - FILTER_CENTRE * (2**levels - 1)
    return 2.0 * i / (resolution - 1) - 1.0


def region_mask(boxes: Sequence[Box], coarse_size: int, resolution: int, levels: int,
                margin: float = 0.0) -> np.ndarray:
    """(C, C, C) float mask in [0, 1]: 1 inside the union of boxes, linear ramp over ``margin``."""
    x = coarse_positions(coarse_size, resolution, levels)
    mask = np.zeros((coarse_size,) * 3)
    for b in boxes:
        axes = []
        for ax in range(3):
            outside = np.maximum(b.min[ax] - x, 0) + np.maximum(x - b.max[ax], 0)
            axes.append(np.clip(1 - outside / margin, 0, 1) if margin > 0 else (outside == 0).astype(float))
        mask = np.maximum(mask, axes[0][:, None, None] * axes[1][None, :, None] * axes[2][None, None, :])
    if not mask.any():
        raise InvalidRegion("the region covers no coarse voxel; make it larger")
    return mask.astype(np.float32)
