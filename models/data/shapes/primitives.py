"""SDF primitives (numpy, vectorised over (M, 3) points).

Each primitive knows its exact SDF and its bounding box; a shape is the union (min) of parts, whose
SDF is exact outside every part and a tight bound inside where parts overlap. Boxes may have rounded
edges and lean about the x axis, which upholstered shapes (cushions, pillows, reclined backs) need.
Airplanes and lamps add round cones (fuselages, nacelles, stems and arms: exact), capped cones (shades,
bases: exact), extruded convex planforms (wings, fins: exact), rigid turns of any of these (a wing's
dihedral: exact) and differences (open shades: a bound, exact at the zero level set). The formulas of
the cones are Inigo Quilez's well-known closed forms, written here for numpy.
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


@dataclass(frozen=True)
class Sphere:
    """A ball: a lamp's joint, a dome shade's outer and inner surfaces."""

    centre: tuple[float, float, float]
    radius: float

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(p - np.asarray(self.centre), axis=-1) - self.radius

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(self.centre)
        return c - self.radius, c + self.radius


@dataclass(frozen=True)
class RoundCone:
    """Spheres of radius ``ra`` at ``a`` and ``rb`` at ``b`` and the cone tangent to both (a capsule when
    the radii are equal): a fuselage with a round nose, an engine nacelle, a lamp's stem or arm."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    ra: float
    rb: float

    def sdf(self, p: np.ndarray) -> np.ndarray:
        a, ba = np.asarray(self.a), np.asarray(self.b) - np.asarray(self.a)
        l2 = float(ba @ ba)
        rr = self.ra - self.rb
        a2 = l2 - rr * rr
        pa = p - a
        y = pa @ ba
        z = y - l2
        x2 = np.sum((pa * l2 - y[:, None] * ba) ** 2, axis=-1)
        y2, z2 = y * y * l2, z * z * l2
        k = np.sign(rr) * rr * rr * x2
        side = (np.sqrt(np.maximum(x2 * a2 / l2, 0.0)) + y * rr) / l2 - self.ra
        return np.where(np.sign(z) * a2 * z2 > k, np.sqrt(x2 + z2) / l2 - self.rb,
                        np.where(np.sign(y) * a2 * y2 < k, np.sqrt(x2 + y2) / l2 - self.ra, side))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        a, b = np.asarray(self.a), np.asarray(self.b)
        return np.minimum(a - self.ra, b - self.rb), np.maximum(a + self.ra, b + self.rb)


@dataclass(frozen=True)
class CappedCone:
    """A frustum from a disc of radius ``ra`` at ``a`` to one of ``rb`` at ``b`` (flat caps): a shade, a base."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    ra: float
    rb: float

    def sdf(self, p: np.ndarray) -> np.ndarray:
        a, ba = np.asarray(self.a), np.asarray(self.b) - np.asarray(self.a)
        rba = self.rb - self.ra
        baba = float(ba @ ba)
        pa = p - a
        papa = np.sum(pa * pa, axis=-1)
        paba = (pa @ ba) / baba
        x = np.sqrt(np.maximum(papa - paba * paba * baba, 0.0))
        cax = np.maximum(0.0, x - np.where(paba < 0.5, self.ra, self.rb))
        cay = np.abs(paba - 0.5) - 0.5
        f = np.clip((rba * (x - self.ra) + paba * baba) / (rba * rba + baba), 0.0, 1.0)
        cbx, cby = x - self.ra - f * rba, paba - f
        s = np.where((cbx < 0.0) & (cay < 0.0), -1.0, 1.0)
        return s * np.sqrt(np.minimum(cax * cax + cay * cay * baba, cbx * cbx + cby * cby * baba))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact: the box of the two end discs (a disc of radius r and unit normal n reaches r·√(1 − nᵢ²)
        along axis i), so that a shape's normalisation sees its true extent."""
        a, b = np.asarray(self.a, dtype=float), np.asarray(self.b, dtype=float)
        n = (b - a) / np.linalg.norm(b - a)
        reach = np.sqrt(np.clip(1.0 - n * n, 0.0, 1.0))
        return (np.minimum(a - self.ra * reach, b - self.rb * reach),
                np.maximum(a + self.ra * reach, b + self.rb * reach))


@dataclass(frozen=True)
class Slab:
    """A convex polygon (counter-clockwise, in the two axes other than ``axis``, in increasing order)
    extruded ``half`` either side of ``level`` along ``axis``: a wing's planform (axis 1), a fin's (axis 0)."""

    polygon: tuple[tuple[float, float], ...]
    half: float
    axis: int = 1
    level: float = 0.0

    def sdf(self, p: np.ndarray) -> np.ndarray:
        plane = np.delete(p, self.axis, axis=-1)
        v = np.asarray(self.polygon, dtype=float)
        e = np.roll(v, -1, axis=0) - v
        w = plane[:, None, :] - v[None]  # (M, K, 2)
        t = np.clip(np.sum(w * e, -1) / np.sum(e * e, -1), 0.0, 1.0)
        dist = np.sqrt(np.min(np.sum((w - t[..., None] * e) ** 2, -1), axis=1))
        inside = np.all(e[None, :, 0] * w[..., 1] - e[None, :, 1] * w[..., 0] >= 0.0, axis=1)
        d2 = np.where(inside, -dist, dist)
        dh = np.abs(p[:, self.axis] - self.level) - self.half
        q = np.stack([d2, dh], axis=-1)
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(self.polygon, dtype=float)
        lo = np.insert(v.min(axis=0), self.axis, self.level - self.half)
        hi = np.insert(v.max(axis=0), self.axis, self.level + self.half)
        return lo, hi


@dataclass(frozen=True)
class Turned:
    """``part`` turned by ``angle`` about ``axis`` through ``pivot`` (a rigid motion keeps its SDF exact)."""

    part: Primitive
    axis: int
    angle: float
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def _matrix(self, angle: float) -> np.ndarray:
        c, s = np.cos(angle), np.sin(angle)
        i, j = [k for k in range(3) if k != self.axis]
        m = np.eye(3)
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m

    def sdf(self, p: np.ndarray) -> np.ndarray:
        c = np.asarray(self.pivot)
        return self.part.sdf((p - c) @ self._matrix(self.angle) + c)  # rows times R = R⁻¹ applied

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.part.bounds()
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        c = np.asarray(self.pivot)
        world = (corners - c) @ self._matrix(self.angle).T + c
        return world.min(axis=0), world.max(axis=0)


@dataclass(frozen=True)
class Difference:
    """``part`` with ``cut`` removed (max(d, −d_cut)): an open shade is a frustum minus a longer, thinner one."""

    part: Primitive
    cut: Primitive

    def sdf(self, p: np.ndarray) -> np.ndarray:
        return np.maximum(self.part.sdf(p), -self.cut.sdf(p))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The part's box, trimmed where an axis-aligned box cut takes a whole end of it off (a dome shade's
        lower half), so that a shape's normalisation sees its true extent."""
        lo, hi = (v.astype(float).copy() for v in self.part.bounds())
        if not isinstance(self.cut, Box) or self.cut.tilt != 0.0:
            return lo, hi
        clo, chi = self.cut.bounds()
        eps = 1e-9
        for i in range(3):
            others = [k for k in range(3) if k != i]
            if not all(clo[k] <= lo[k] + eps and chi[k] >= hi[k] - eps for k in others):
                continue
            if clo[i] <= lo[i] + eps and chi[i] < hi[i]:
                lo[i] = max(lo[i], chi[i])
            elif chi[i] >= hi[i] - eps and clo[i] > lo[i]:
                hi[i] = min(hi[i], clo[i])
        return lo, hi


Primitive = Box | Cylinder | Sphere | RoundCone | CappedCone | Slab | Turned | Difference


def box_from_bounds(lo: tuple[float, float, float], hi: tuple[float, float, float], radius: float = 0.0,
                    tilt: float = 0.0) -> Box:
    """The box spanning [lo, hi] before any tilt (which turns it about its centre)."""
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    return Box(tuple((lo_a + hi_a) / 2), tuple((hi_a - lo_a) / 2), radius, tilt)
