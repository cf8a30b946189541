"""Surface sampling and per-shape normalisation of point clouds (the first two steps of every metric).

Papers disagree on both steps, which moves CD/EMD by integer factors, so both are explicit here and
the chosen mode is recorded next to every number (see docs/evaluation.md).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import trimesh

DEFAULT_POINTS = 2048  # points per shape, as in the paper (2048 per mesh, third-party report)
NormalizeMode = Literal["bbox", "sphere", "none"]
NORMALIZE_MODES: tuple[str, ...] = ("bbox", "sphere", "none")

Seed = int | np.random.SeedSequence | np.random.Generator


def sample_surface(mesh: trimesh.Trimesh, n: int = DEFAULT_POINTS, seed: Seed = 0) -> np.ndarray:
    """``n`` points uniformly distributed over the surface area of ``mesh``, as (n, 3) float32.

    Uniform by area: a face is drawn with probability proportional to its area (inverse CDF of the
    cumulative areas), then a point is drawn uniformly inside it (two uniforms, folded back into the
    triangle when they leave it). This is ``trimesh.sample.sample_surface``; the same ``seed`` gives the
    same points for the same mesh and trimesh version.
    """
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    if len(mesh.faces) == 0 or not float(mesh.area) > 0.0:
        raise ValueError("cannot sample a mesh with no surface area")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    points, _ = trimesh.sample.sample_surface(mesh, int(n), seed=rng)
    return np.asarray(points, dtype=np.float32)


def normalize_points(points: np.ndarray, mode: NormalizeMode | str = "bbox") -> np.ndarray:
    """Normalise each shape of an (N, 3) cloud or an (M, N, 3) stack on its own.

    - ``bbox``: centre on the bounding-box centre, scale so the longest side spans [-1, 1]
      (half-extent 1; aspect ratio kept).
    - ``sphere``: centre on the centroid (mean point), scale so the farthest point is at radius 1
      (the authors' ``normalize_point_cloud``, and LAS-Diffusion's protocol).
    - ``none``: unchanged (the shapes' own frame, e.g. the [-0.9, 0.9] mesh frame of this repo).

    Returns float32; a degenerate shape (all points equal) is only centred.
    """
    if mode not in NORMALIZE_MODES:
        raise ValueError(f"unknown normalisation {mode!r}; choose one of {NORMALIZE_MODES}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f"expected (N, 3) or (M, N, 3) points, got shape {pts.shape}")
    if mode == "none":
        return pts.astype(np.float32)
    if mode == "bbox":
        lo, hi = pts.min(axis=-2, keepdims=True), pts.max(axis=-2, keepdims=True)
        centre = (lo + hi) / 2.0
        scale = (hi - lo).max(axis=-1, keepdims=True) / 2.0
    else:
        centre = pts.mean(axis=-2, keepdims=True)
        scale = np.linalg.norm(pts - centre, axis=-1, keepdims=True).max(axis=-2, keepdims=True)
    scale = np.where(scale > 0, scale, 1.0)
    return ((pts - centre) / scale).astype(np.float32)
