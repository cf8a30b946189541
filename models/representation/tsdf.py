"""Narrow-band truncated signed distance field of a mesh on ``linspace(-1, 1, N)³`` ('ij').

Why this design:
- Exact unsigned distance only where it matters (``models.narrowband``): 16³ blocks and 4³
  sub-blocks keep only the triangles that can be the closest one of a voxel closer than ``clip``;
  blocks with none are the constant. Exact to float64 rounding, ~20× faster than one libigl AABB
  query per voxel on the shared furniture at 256³.
- Inside/outside from the **generalized winding number** (libigl's fast Barnes–Hut version),
  which is robust to holes, double-sided faces and polygon soups. Evaluating it at every voxel is
  the slow part, so it is evaluated once per connected component of the far region |d| > h/2 (a
  surface crossing the edge between two 6-neighbours passes within half a voxel of one of them, so
  the sign is constant on each component), at a few samples per component. Shell voxels (|d| ≤ h/2)
  take the sign of a neighbour they reach along a grid edge that meets no triangle (the winding
  number is continuous along it); the few left (boxed in by crossings) get their own winding number.
  A component whose samples disagree (it leaks through a hole) falls back to per-voxel winding
  numbers inside the band and on a stride-k subgrid beyond it, and its shell to per-voxel ones.
- **Faces hidden inside the solid** (game and CAD assets often sink a cushion box into its frame: 45%
  of a KayKit armchair's faces) count as surface for the distance, so they pull the field toward 0
  deep inside. No level set shows that at full resolution, but a filtered field (the pyramid without
  its finest detail) opens cavities and grooves there. ``interior="visible"`` instead raises each
  inside voxel to its Euclidean distance to the nearest outside voxel less one voxel: a lower bound
  of its distance to the boundary wherever the outside is at least a voxel wide (a narrower gap, which
  no voxel samples, loses the dip it left). It leaves every voxel with an outside 6-neighbour (all
  that marching cubes reads) as it was, so the zero level set stays the same (:func:`interior_to_visible`).
  It is not the default: with the bundled chair model's detail predictor it makes real armchairs'
  inversions worse (docs/inversion_real.md).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage

from wavediff.models.representation import INTERIORS, Interior

DEFAULT_CLIP = 0.1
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


def _sign_inside(mesh: trimesh.Trimesh, unsigned: np.ndarray, cross: np.ndarray, clip: float) -> np.ndarray:
    """Boolean inside mask from winding numbers, evaluated sparsely (see module docstring)."""
    from wavediff.models.representation.narrowband import component_samples, propagate_sign

    n = unsigned.shape[0]
    g = np.linspace(-1.0, 1.0, n)
    h = 2.0 / (n - 1)
    # A surface crossing the edge between two 6-neighbours passes within h/2 of one of them.
    shell = unsigned <= 0.5 * h
    labels, n_comp = ndimage.label(~shell)
    state = np.full(unsigned.shape, -1, dtype=np.int8)
    inside = np.zeros(unsigned.shape, dtype=bool)
    if n_comp:
        flat = labels.ravel()
        picks, owners = component_samples(flat, np.bincount(flat, minlength=n_comp + 1), _SAMPLES_PER_COMPONENT)
        w = winding_number(g[np.stack(np.unravel_index(picks, unsigned.shape), -1)], mesh) > 0.5
        votes_in = np.bincount(owners, weights=w, minlength=n_comp + 1)
        votes_all = np.bincount(owners, minlength=n_comp + 1)
        comp_inside = votes_in > votes_all / 2.0
        leaky = (votes_in > 0) & (votes_in < votes_all)
        leaky[0] = False
        far = ~shell
        inside[far] = comp_inside[labels[far]]
        state[far] = np.where(leaky[labels[far]], -2, inside[far])
        if leaky.any():
            _resolve_leaks(mesh, unsigned, shell, leaky[labels], inside, clip, g)
    # Shell voxels take the sign of a neighbour reached without crossing a triangle; the rest (the
    # shell next to leaking components, voxels boxed in by crossings) get per-voxel winding numbers.
    if propagate_sign(state.ravel(), cross.ravel()):  # ravel of a contiguous array: a view, updated in place
        ui = np.argwhere(state == -1)
        state[tuple(ui.T)] = winding_number(g[ui], mesh) > 0.5
    inside[shell] = state[shell] == 1
    return inside


def _resolve_leaks(mesh: trimesh.Trimesh, unsigned: np.ndarray, shell: np.ndarray, in_leaky: np.ndarray,
                   inside: np.ndarray, clip: float, g: np.ndarray) -> None:
    """Far voxels of a component whose samples disagree (it leaks through a hole): per-voxel winding
    numbers inside the band, a stride-k subgrid beyond it (where w varies slowly). ``g``: grid axis."""
    h = g[1] - g[0]
    in_leaky = in_leaky & ~shell
    redo = in_leaky & (unsigned < clip)
    ri = np.argwhere(redo)
    inside[redo] = winding_number(g[ri], mesh) > 0.5
    k = max(1, int(clip / h / 3))
    sub = g[::k]
    far = in_leaky & ~redo
    fi = np.argwhere(far)
    cell = np.minimum(fi // k, len(sub) - 1)
    uniq, inv = np.unique(cell, axis=0, return_inverse=True)
    inside[far] = (winding_number(sub[uniq], mesh) > 0.5)[inv.ravel()]


def compute_tsdf(mesh: trimesh.Trimesh, resolution: int = 256, clip: float = DEFAULT_CLIP,
                 interior: Interior = "faces") -> np.ndarray:
    """float32 (N,N,N) TSDF, negative inside, clipped to ±clip; the mesh should be normalised first.
    ``interior``: inside, the distance to the nearest face ("faces") or a bound of the distance to the
    visible surface that ignores faces hidden in the solid ("visible"; see the module docstring)."""
    if interior not in INTERIORS:
        raise ValueError(f"interior must be one of {INTERIORS}, not {interior!r}")
    if resolution < 8:
        raise ValueError("resolution must be at least 8")
    from wavediff.models.representation.narrowband import band_unsigned

    unsigned, cross = band_unsigned(mesh.vertices, mesh.faces, resolution, clip)
    inside = _sign_inside(mesh, unsigned, cross, clip)
    depth = interior_to_visible(unsigned, inside, clip) if interior == "visible" else unsigned
    return np.where(inside, -depth, unsigned).astype(np.float32)


def interior_to_visible(unsigned: np.ndarray, inside: np.ndarray, clip: float) -> np.ndarray:
    """Distances of inside voxels raised to their distance to the nearest outside voxel less one voxel
    (a lower bound of the distance to the boundary where the outside is at least a voxel wide), so faces
    hidden inside the solid stop pulling the field toward 0. ``unsigned`` is clipped at ``clip``, and so is
    the result; only its inside voxels are meant to be used."""
    h = 2.0 / (unsigned.shape[0] - 1)
    if inside.all() or not inside.any():
        return unsigned
    to_outside = ndimage.distance_transform_edt(inside) * h
    return np.minimum(np.maximum(unsigned, to_outside - h), clip)


def set_threads(threads: int) -> None:
    """Cap the numba kernels' threads (several processes on one host should share the cores)."""
    import numba

    most = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # numba.config sets it via globals()
    numba.set_num_threads(min(threads, most))


def warm_up() -> None:
    """Compile the numba kernels (or load them from numba's on-disk cache) on a tiny grid."""
    compute_tsdf(trimesh.creation.icosphere(1), 16)
