"""Axis-aligned SDF primitives (numpy, vectorised over (M, 3) points).

Each primitive knows its exact SDF and its bounding box; a shape is the union (min) of parts, whose
SDF is exact outside every part and a tight bound inside where parts overlap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    centre: tuple[float, float, float]
    half: tuple[float, float, float]

    def sdf(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(p - np.asarray(self.centre)) - np.asarray(self.half)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(q.max(axis=-1), 0.0)
        return outside + inside

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c, h = np.asarray(self.centre), np.asarray(self.half)
        return c - h, c + h


@dataclass(frozen=True)
class Cylinder:
    """Finite cylinder along ``axis`` (0=x, 1=y, 2=z)."""

    centre: tuple[float, float, float]
    radius: float
    half_length: float
    axis: int = 1

    def sdf(self, p: np.ndarray) -> np.ndarray:
        q = p - np.asarray(self.centre)
        a = q[..., self.axis]
        radial = np.linalg.norm(np.delete(q, self.axis, axis=-1), axis=-1)
        d = np.stack([radial - self.radius, np.abs(a) - self.half_length], axis=-1)
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        h = np.full(3, self.radius)
        h[self.axis] = self.half_length
        c = np.asarray(self.centre)
        return c - h, c + h


Primitive = Box | Cylinder


def box_from_bounds(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> Box:
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return Box(tuple((lo_a + hi_a) / 2), tuple((hi_a - lo_a) / 2))
