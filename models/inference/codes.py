"""Shape codes: what conditions the generator, and what a shape handle stores.

Inversion refines each residual block's AdaGN projection of z (the authors' later variant), because it
inverts better than refining z (``benchmarks/bench_manipulation.py``). So a code is z plus an optional
*offset* added to the concatenated projections: block k scales its features by W_k·z + b_k + offset_k.
Why z plus an offset rather than the bare projections: z keeps its latent-space meaning (the encoder's
output, a generated shape's code), and because the projections are affine in z, interpolating
(z, offset) linearly is exactly interpolating the projections linearly; ``slerp`` moves z on the sphere
and the offset linearly.

A code may also hold ``noise``: the shape's x_T, found by deterministic DDIM inversion of its coarse
volume under its code (DiffAE's "stochastic code"; ``Pipeline.invert_noise``). The bundled model's z
conditions only weakly (``benchmarks/bench_encoder.py``), so sampling from fresh noise lands near the
same shape whatever the code; from its own x_T, a shape comes back (coarse error 4% of the distance
between two chairs), and a path that slerps x_T as it moves z goes from A to B. Stored as one ``.npz``
with arrays ``z`` and, when present, ``offset`` and ``noise``; a bare ``.npy`` of z (handles from
before the offsets) still loads.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

METHODS = ("linear", "slerp")


def spread(vectors: np.ndarray) -> float:
    """Mean pairwise distance between the rows of ``vectors`` over their mean norm.

    The collapse measure for an encoder's codes (or their projections): ~0 when every shape gets the
    same code.
    """
    v = np.asarray(vectors, dtype=np.float64)
    n = v.shape[0]
    dist = np.linalg.norm(v[:, None] - v[None], axis=-1)
    return float(dist.sum() / (n * (n - 1)) / np.linalg.norm(v, axis=1).mean())


@dataclass(frozen=True, eq=False)
class ShapeCode:
    z: np.ndarray
    offset: np.ndarray | None = None
    noise: np.ndarray | None = None  # x_T (1, C, C, C)

    def with_noise(self, noise: np.ndarray | None) -> ShapeCode:
        return ShapeCode(self.z, self.offset, None if noise is None else np.asarray(noise, dtype=np.float32))

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        arrays = {"z": np.asarray(self.z, dtype=np.float32)}
        if self.offset is not None:
            arrays["offset"] = np.asarray(self.offset, dtype=np.float32)
        if self.noise is not None:
            arrays["noise"] = np.asarray(self.noise, dtype=np.float32)
        np.savez(buf, **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> ShapeCode:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if isinstance(loaded, np.ndarray):  # a bare .npy latent
            return cls(loaded.astype(np.float32))
        with loaded:
            if "z" not in loaded.files:
                raise ValueError("a shape code needs an array 'z'")
            arrays = {k: loaded[k].astype(np.float32) if k in loaded.files else None for k in ("offset", "noise")}
            return cls(loaded["z"].astype(np.float32), **arrays)

    def check(self, latent_dim: int, offset_dim: int, coarse_size: int | None = None) -> str | None:
        """Why this code cannot condition a model with these sizes, or None when it can."""
        if self.z.shape != (latent_dim,):
            return f"a latent of shape {self.z.shape}, this model's is ({latent_dim},)"
        if self.offset is not None and self.offset.shape != (offset_dim,):
            return f"projection offsets of shape {self.offset.shape}, this model's are ({offset_dim},)"
        want = (1, *[coarse_size] * 3) if coarse_size is not None else None
        if want is not None and self.noise is not None and self.noise.shape != want:
            return f"noise of shape {self.noise.shape}, this model's is {want}"
        if not all(np.isfinite(a).all() for a in (self.z, self.offset, self.noise) if a is not None):
            return "non-finite values"
        return None


def lerp(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    return (1 - alpha) * a + alpha * b


def slerp(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical interpolation (norms interpolated linearly), linear when a ∥ b."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    cos = float(np.clip(np.dot(a, b) / max(na * nb, 1e-12), -1, 1))
    omega = np.arccos(cos)
    if omega < 1e-4:
        return lerp(a, b, alpha)
    direction = (np.sin((1 - alpha) * omega) * a / na + np.sin(alpha * omega) * b / nb) / np.sin(omega)
    return direction * ((1 - alpha) * na + alpha * nb)


def slerp_noise(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """x_T along the great circle (DDIM's interpolation of noise): a lerp would shrink its norm mid-way,
    below the noise level the sampler expects at t = T."""
    flat = slerp(a.ravel().astype(np.float64), b.ravel().astype(np.float64), alpha)
    return flat.reshape(a.shape).astype(np.float32)


def interpolate(a: ShapeCode, b: ShapeCode, alpha: float, method: str = "linear") -> ShapeCode:
    """The code at α along the path from a (α = 0) to b (α = 1); a missing offset counts as zero. The
    noise is slerped (whatever ``method``) when both codes have one, and dropped otherwise."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}")
    z = (lerp if method == "linear" else slerp)(np.asarray(a.z), np.asarray(b.z), alpha).astype(np.float32)
    noise = slerp_noise(a.noise, b.noise, alpha) if a.noise is not None and b.noise is not None else None
    if a.offset is None and b.offset is None:
        return ShapeCode(z, None, noise)
    oa = a.offset if a.offset is not None else np.zeros_like(b.offset)
    ob = b.offset if b.offset is not None else np.zeros_like(oa)
    return ShapeCode(z, lerp(oa, ob, alpha).astype(np.float32), noise)
