"""SDF primitives (numpy, vectorised over (M, 3) points).

Each primitive knows its exact SDF and its bounding box; a shape is the union (min) of parts, whose
SDF is exact outside every part and a tight bound inside where parts overlap. Boxes may have rounded
edges and lean about the x axis, which upholstered shapes (cushions, pillows, reclined backs) need.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """Box of half-extents ``half``; ``radius`` rounds its edges (within ``half``), ``tilt`` turns it
    about the x axis through its centre (radians; positive leans its top toward −z, backward)."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    radius: float = 0.0
    tilt: float = 0.0

    def _local(self, p: np.ndarray) -> np.ndarray:
        q = p - np.asarray(self.centre)
        return q if self.tilt == 0.0 else _turn_x(q, self.tilt)  # undo the lean

    def sdf(self, p: np.ndarray) -> np.ndarray:
        q = np.abs(self._local(p)) - (np.asarray(self.half) - self.radius)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(q.max(axis=-1), 0.0)
        return outside + inside - self.radius

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c, h = np.asarray(self.centre), np.asarray(self.half)
        if self.tilt == 0.0:
            return c - h, c + h
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
        world = _turn_x(corners, -self.tilt)
        return c + world.min(axis=0), c + world.max(axis=0)


def _turn_x(v: np.ndarray, angle: float) -> np.ndarray:
    """(..., 3) vectors turned by ``angle`` about the x axis (+y toward +z)."""
    c, s = np.cos(angle), np.sin(angle)
    y, z = v[..., 1], v[..., 2]
    return np.stack([v[..., 0], c * y - s * z, s * y + c * z], axis=-1)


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


def box_from_bounds(lo: tuple[float, float, float], hi: tuple[float, float, float], radius: float = 0.0,
                    tilt: float = 0.0) -> Box:
    """The box spanning [lo, hi] before any tilt (which turns it about its centre)."""
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return Box(tuple((lo_a + hi_a) / 2), tuple((hi_a - lo_a) / 2), radius, tilt)
