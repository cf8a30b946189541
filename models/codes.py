"""Shape codes: what conditions the generator, and what a shape handle stores.

Inversion refines each residual block's AdaGN projection of z (the authors' later variant), because it
inverts better than refining z (``benchmarks/bench_manipulation.py``). So a code is z plus an optional
*offset* added to the concatenated projections: block k scales its features by W_k·z + b_k + offset_k.
Why z plus an offset rather than the bare projections: z keeps its latent-space meaning (the encoder's
output, a generated shape's code), and because the projections are affine in z, interpolating
(z, offset) linearly is exactly interpolating the projections linearly; ``slerp`` moves z on the sphere
and the offset linearly. Stored as one ``.npz`` with arrays ``z`` and, when refined, ``offset``; a bare
``.npy`` of z (handles from before the offsets) still loads.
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

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        arrays = {"z": np.asarray(self.z, dtype=np.float32)}
        if self.offset is not None:
            arrays["offset"] = np.asarray(self.offset, dtype=np.float32)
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
            offset = loaded["offset"].astype(np.float32) if "offset" in loaded.files else None
            return cls(loaded["z"].astype(np.float32), offset)

    def check(self, latent_dim: int, offset_dim: int) -> str | None:
        """Why this code cannot condition a model with these sizes, or None when it can."""
        if self.z.shape != (latent_dim,):
            return f"a latent of shape {self.z.shape}, this model's is ({latent_dim},)"
        if self.offset is not None and self.offset.shape != (offset_dim,):
            return f"projection offsets of shape {self.offset.shape}, this model's are ({offset_dim},)"
        if not np.isfinite(self.z).all() or (self.offset is not None and not np.isfinite(self.offset).all()):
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


def interpolate(a: ShapeCode, b: ShapeCode, alpha: float, method: str = "linear") -> ShapeCode:
    """The code at α along the path from a (α = 0) to b (α = 1); a missing offset counts as zero."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}")
    z = (lerp if method == "linear" else slerp)(np.asarray(a.z), np.asarray(b.z), alpha)
    if a.offset is None and b.offset is None:
        return ShapeCode(z.astype(np.float32))
    oa = a.offset if a.offset is not None else np.zeros_like(b.offset)
    ob = b.offset if b.offset is not None else np.zeros_like(oa)
    return ShapeCode(z.astype(np.float32), lerp(oa, ob, alpha).astype(np.float32))
