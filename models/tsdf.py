"""Narrow-band truncated signed distance field of a mesh on ``linspace(-1, 1, N)³`` ('ij').

Why this design:
- Exact unsigned distance (libigl's AABB point–triangle query) only where it matters: the grid is
  cut into blocks; a block whose centre is farther than ``clip`` + its half-diagonal from the
  surface cannot contain a voxel with |d| < clip and is filled with the constant.
- Inside/outside from the **generalized winding number** (libigl's fast Barnes–Hut version),
  which is robust to holes, double-sided faces and polygon soups. Evaluating it at every voxel is
  the slow part, so it is evaluated exactly on the thin shell |d| ≤ one voxel and, elsewhere, once
  per connected component of the far region (the surface cannot pass between two 6-neighbours that
  are both farther than half a voxel from it, so the sign is constant on each component). A
  component whose samples disagree (it leaks through a hole) falls back to per-voxel winding
  numbers inside the band and on a stride-k subgrid beyond it.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage

DEFAULT_CLIP = 0.1
_BLOCK = 8
_SAMPLES_PER_COMPONENT = 16


def grid_points(n: int) -> np.ndarray:
    """(n³, 3) sample positions in 'ij' order, the same grid the authors use."""
    g = np.linspace(-1.0, 1.0, n)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)


def _mesh_arrays(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    f = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    return v, f


def unsigned_distance(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Exact Euclidean distance of each point to the triangle set."""
    import igl

    v, f = _mesh_arrays(mesh)
    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64), v, f)
    return np.sqrt(d2)


def winding_number(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Generalized winding number (≈1 inside, ≈0 outside, fractional near holes)."""
    import igl

    v, f = _mesh_arrays(mesh)
    return igl.fast_winding_number(v, f, np.ascontiguousarray(points, dtype=np.float64))


def _band_unsigned(mesh: trimesh.Trimesh, n: int, clip: float) -> np.ndarray:
    """Unsigned distance clipped at ``clip``, computed exactly only in blocks near the surface."""
    g = np.linspace(-1.0, 1.0, n)
    h = 2.0 / (n - 1)
    nb = -(-n // _BLOCK)
    starts = np.arange(nb) * _BLOCK
    stops = np.minimum(starts + _BLOCK, n)
    centres_1d = (g[starts] + g[stops - 1]) / 2.0
    half_diag = np.sqrt(3.0) * (_BLOCK - 1) * h / 2.0
    cc = np.stack(np.meshgrid(centres_1d, centres_1d, centres_1d, indexing="ij"), -1).reshape(-1, 3)
    near = (unsigned_distance(cc, mesh) < clip + half_diag).reshape(nb, nb, nb)
    out = np.full((n, n, n), clip, dtype=np.float32)
    bi = np.argwhere(near)
    if len(bi) == 0:
        return out
    # Gather every voxel of every near block, query once (one call amortises the AABB build).
    off = np.stack(np.meshgrid(*(np.arange(_BLOCK),) * 3, indexing="ij"), -1).reshape(-1, 3)
    idx = (bi[:, None, :] * _BLOCK + off[None]).reshape(-1, 3)
    idx = idx[(idx < n).all(axis=1)]
    d = unsigned_distance(g[idx], mesh)
    out[idx[:, 0], idx[:, 1], idx[:, 2]] = np.minimum(d, clip)
    return out


def _sign_inside(mesh: trimesh.Trimesh, unsigned: np.ndarray, clip: float) -> np.ndarray:
    """Boolean inside mask from winding numbers, evaluated sparsely (see module docstring)."""
    n = unsigned.shape[0]
    g = np.linspace(-1.0, 1.0, n)
    h = 2.0 / (n - 1)
    inside = np.zeros(unsigned.shape, dtype=bool)
    shell = unsigned <= h
    if shell.any():
        si = np.argwhere(shell)
        inside[shell] = winding_number(g[si], mesh) > 0.5
    labels, n_comp = ndimage.label(~shell)
    if n_comp == 0:
        return inside
    flat = labels.ravel()
    order = np.argsort(flat, kind="stable")
    bounds = np.searchsorted(flat[order], np.arange(1, n_comp + 2))
    rng = np.random.default_rng(0)
    picks, owners = [], []
    for c in range(n_comp):
        members = order[bounds[c]:bounds[c + 1]]
        k = min(_SAMPLES_PER_COMPONENT, len(members))
        picks.append(members[rng.choice(len(members), size=k, replace=False)])
        owners.append(np.full(k, c + 1))
    picks_a, owners_a = np.concatenate(picks), np.concatenate(owners)
    w = winding_number(g[np.stack(np.unravel_index(picks_a, unsigned.shape), -1)], mesh) > 0.5
    votes_in = np.bincount(owners_a, weights=w, minlength=n_comp + 1)
    votes_all = np.bincount(owners_a, minlength=n_comp + 1)
    comp_inside = votes_in > votes_all / 2.0
    inside_far = comp_inside[labels]
    leaky = (votes_in > 0) & (votes_in < votes_all)
    leaky[0] = False
    if leaky.any():
        in_leaky = leaky[labels] & ~shell
        # Band voxels of a leaky component: exact per-voxel winding numbers.
        redo = in_leaky & (unsigned < clip)
        ri = np.argwhere(redo)
        inside_far[redo] = winding_number(g[ri], mesh) > 0.5
        # Farther voxels (≥ clip from the surface, where w varies slowly): winding numbers on a
        # stride-k subgrid, spread to each voxel from its subgrid cell.
        k = max(1, int(clip / h / 3))
        sub = g[::k]
        far = in_leaky & ~redo
        fi = np.argwhere(far)
        cell = np.minimum(fi // k, len(sub) - 1)
        uniq, inv = np.unique(cell, axis=0, return_inverse=True)
        w = winding_number(sub[uniq], mesh) > 0.5
        inside_far[far] = w[inv.ravel()]
    inside[~shell] = inside_far[~shell]
    return inside


def compute_tsdf(mesh: trimesh.Trimesh, resolution: int = 256, clip: float = DEFAULT_CLIP) -> np.ndarray:
    """float32 (N,N,N) TSDF, negative inside, clipped to ±clip; the mesh should be normalised first."""
    if resolution < 8:
        raise ValueError("resolution must be at least 8")
    unsigned = _band_unsigned(mesh, resolution, clip)
    inside = _sign_inside(mesh, unsigned, clip)
    return np.where(inside, -unsigned, unsigned).astype(np.float32)
