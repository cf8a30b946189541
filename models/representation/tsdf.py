"""Narrow-band truncated signed distance field of a mesh on ``linspace(-1, 1, N)³`` ('ij').

Why this design:
- Exact unsigned distance only where it matters (``models.narrowband``): 16³ blocks and 4³
  sub-blocks keep only the triangles that can be the closest one of a voxel closer than ``clip``;
  blocks with none are the constant. Exact to float64 rounding, ~20× faster than one libigl AABB
  query per voxel on the shared furniture at 256³.
- Inside/outside from the **generalized winding number** (libigl's fast Barnes–Hut version),
  inside where |w| > 1/2. Evaluating it at every voxel is
  the slow part, so it is evaluated once per connected component of the far region |d| > h/2 (a
  surface crossing the edge between two 6-neighbours passes within half a voxel of one of them, so
  the sign is constant on each component), at a few samples per component. Shell voxels (|d| ≤ h/2)
  take the sign of a neighbour they reach along a grid edge that meets no triangle (the winding
  number is continuous along it); the few left (boxed in by crossings) get their own winding number.
  A component whose samples disagree (it leaks through a hole) takes, voxel by voxel, w at the nearest
  point of the coarsest power-of-two subgrid that is closer than the voxel's distance to the surface (so
  no triangle lies between them); its voxels within two of the surface, like the shell, take a neighbour's.
- **Open meshes** (edges that do not cancel as a chain, so w is fractional somewhere) also get samples
  1.5 voxels off both sides of up to 8192 faces: the inside of a leaking component can be a small share
  of it (a seat that lost a face: 3% of its component at 64³, which even samples missed, so the TSDF came
  out empty). An inside region of a leaking component whose boundary is less than half surface is
  dropped: a hole's cap is a small part of an open box's boundary, but the winding number of single-sided
  planes also fills the corner between them (a seat and its back), bounded mostly by free space.
- **Double-sided parts** (every face stored twice with opposite winding, as SketchUp, 3D Warehouse and
  ShapeNet export; a face and its twin cancel, so w ≈ 0 everywhere): a part where most faces have a twin
  keeps one face of each, oriented consistently and outward (:func:`winding_surface`).
- **A solid from any surface.** Faces with a point that no inside voxel lies within two voxels of
  (``loose_faces``: single-sided planes, open shells with no inside, parts thinner than a voxel) become a
  solid :data:`SHELL` voxels thick on each side: the field is the union min(f, d_loose − t), the exact
  distance to the thickened surface outside it. A closed, well-oriented mesh whose parts the grid shows
  has no loose face, so its field is exactly the winding number's (docs/uploads.md measures both).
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

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage

from wavediff.models.representation import INTERIORS, Interior

DEFAULT_CLIP = 0.1
# Half-thickness, in voxels, of the solid around surface that bounds no inside: plates two voxels thick. Measured
# through the bundled models' detail predictor (docs/uploads.md): 0.5 is lost in the coarse volume (CD×10³ mean 31,
# up to 132), 1.0 comes back (mean 1.6, worst 5.7), thicker only adds thickness (1.5: mean 2.6). At or above √3/2
# no point of the surface is farther than t from every voxel, so no part is lost between them.
SHELL = 1.0
_SAMPLES_PER_COMPONENT = 16
_FACE_VOTES = 8192  # faces sampled on both sides to find components that leak (open meshes only)
_INSIDE = 0.5  # |w| above this is inside
_WALLED = 0.5  # least share of an open inside region's boundary that must be surface (_drop_unwalled)
_REACH = 2  # voxels around a surface point searched for an inside voxel (loose_faces)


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
    return _winding(points, Surface(*_mesh_arrays(mesh), closed=False))


def _winding(points: np.ndarray, surface: Surface) -> np.ndarray:
    import igl

    return igl.fast_winding_number(surface.vertices, surface.faces, np.ascontiguousarray(points, dtype=np.float64))


def _is_inside(w: np.ndarray) -> np.ndarray:
    """Inside where |w| > 1/2: a closed, outward mesh has w ∈ {0, 1, 2, ...}; |w| also keeps a part whose
    faces all point inward (w = −1), which a reoriented double-sided part may still be."""
    return np.abs(w) > _INSIDE


@dataclass(frozen=True)
class Surface:
    """The triangles whose winding number decides inside; ``closed``: every edge is met as often in one
    direction as in the other (the mesh bounds a chain), so w is an integer wherever it is defined."""

    vertices: np.ndarray  # (V, 3) float64, C-contiguous
    faces: np.ndarray  # (F, 3) int64, C-contiguous
    closed: bool


def _welded(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices at equal positions merged (exporters split them at seams and give twins their own)."""
    uniq, ids = np.unique(v, axis=0, return_inverse=True)
    return np.ascontiguousarray(uniq), np.ascontiguousarray(ids.reshape(-1)[f])


def _closed(f: np.ndarray) -> bool:
    """Whether every edge of the (welded) faces is used as often a→b as b→a (repeated vertices ignored)."""
    a, b = f.ravel(), np.roll(f, -1, axis=1).ravel()
    real = a != b
    a, b = a[real], b[real]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    _, which = np.unique(lo * (int(f.max()) + 1) + hi, return_inverse=True)
    return not np.bincount(which, weights=np.where(a < b, 1.0, -1.0)).any()


def _twins(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per welded face, the id of its vertex set and whether some face on that set runs the other way."""
    key = np.sort(f, axis=1)
    r = np.argmin(f, axis=1)
    rolled = np.take_along_axis(f, (r[:, None] + np.arange(3)) % 3, axis=1)
    forward = rolled[:, 1] < rolled[:, 2]  # the cyclic order, seen from the smallest vertex id
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.reshape(-1)
    both = (np.bincount(group, weights=forward) > 0) & (np.bincount(group, weights=~forward) > 0)
    degenerate = (key[:, 0] == key[:, 1]) | (key[:, 1] == key[:, 2])
    return group, both[group] & ~degenerate


def winding_surface(vertices: np.ndarray, faces: np.ndarray) -> Surface:
    """The surface whose winding number says inside: the mesh itself, except that each part stored double-sided
    (most of its faces have a twin on the same vertices with opposite winding: a face and its twin cancel, so
    w ≈ 0 everywhere) keeps one face of each twin set, oriented consistently (libigl ``bfs_orient``) and outward
    (``orient_outward``). Twins between single-sided parts (two boxes sharing a face) are kept: they cancel
    exactly where the shared face is no boundary of the union."""
    import igl
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    wv, wf = _welded(v, f)
    group, twinned = _twins(wf)
    if not twinned.any():
        return Surface(v, f, _closed(wf))
    nf = len(wf)
    graph = coo_matrix((np.ones(3 * nf), (np.repeat(np.arange(nf), 3), nf + wf.ravel())), shape=(nf + len(wv),) * 2)
    _, part = connected_components(graph, directed=False)
    part = part[:nf]
    share = np.bincount(part, weights=twinned) / np.maximum(np.bincount(part), 1)
    double = share[part] > 0.5
    if not double.any():
        return Surface(v, f, _closed(wf))
    _, first = np.unique(group[double], return_index=True)
    once = wf[np.flatnonzero(double)[first]]
    oriented, comp = igl.bfs_orient(np.ascontiguousarray(once))
    outward, _ = igl.orient_outward(wv, oriented, np.ascontiguousarray(comp.reshape(-1, 1)))
    out = np.ascontiguousarray(np.vstack([wf[~double], outward]), dtype=np.int64)
    return Surface(wv, out, _closed(out))


def _face_votes(surface: Surface, shell: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Flat indices of far voxels 1.5 voxels off either side of (up to 8192 of) the faces: where a component
    leaking through a hole holds both an inside and an outside, these find both."""
    v, f = surface.vertices, surface.faces
    f = f[np.linspace(0, len(f) - 1, min(len(f), _FACE_VOTES)).astype(np.int64)]
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    keep = length > 0
    normal = normal[keep] / length[keep, None]
    centre = tri[keep].mean(axis=1)
    h = g[1] - g[0]
    pts = np.concatenate([centre + 1.5 * h * normal, centre - 1.5 * h * normal])
    idx = np.clip(np.rint((pts - g[0]) / h).astype(np.int64), 0, len(g) - 1)
    flat = np.unique(np.ravel_multi_index(tuple(idx.T), shell.shape))
    return flat[~shell.ravel()[flat]]


def _sign_inside(surface: Surface, unsigned: np.ndarray, cross: np.ndarray, clip: float) -> np.ndarray:
    """Boolean inside mask from winding numbers, evaluated sparsely (see module docstring)."""
    from wavediff.models.representation.narrowband import component_samples, propagate_sign

    n = unsigned.shape[0]
    g = np.linspace(-1.0, 1.0, n)
    h = 2.0 / (n - 1)
    # A surface crossing the edge between two 6-neighbours passes within h/2 of one of them.
    shell = unsigned <= 0.5 * h
    labels, n_comp = ndimage.label(~shell)
    state = np.full(unsigned.shape, -1, dtype=np.int8)  # 0 outside, 1 inside, -1 not known yet
    if n_comp:
        flat = labels.ravel()
        picks, owners = component_samples(flat, np.bincount(flat, minlength=n_comp + 1), _SAMPLES_PER_COMPONENT)
        if not surface.closed:  # w is fractional somewhere: a component may leak through a hole
            extra = np.setdiff1d(_face_votes(surface, shell, g), picks)
            picks, owners = np.concatenate([picks, extra]), np.concatenate([owners, flat[extra]])
        w = _is_inside(_winding(g[np.stack(np.unravel_index(picks, unsigned.shape), -1)], surface))
        votes_in = np.bincount(owners, weights=w, minlength=n_comp + 1)
        votes_all = np.bincount(owners, minlength=n_comp + 1)
        comp_inside = votes_in > votes_all / 2.0
        leaky = (votes_in > 0) & (votes_in < votes_all)
        leaky[0] = False
        far = ~shell
        state[far] = comp_inside[labels[far]]
        if leaky.any():
            in_leaky = leaky[labels] & far
            _resolve_leaks(surface, unsigned, in_leaky, state, clip, g)
            _drop_unwalled(state, in_leaky)
    # Voxels not known yet (the shell, and a leaking component's voxels beside the surface) take the sign of a
    # neighbour reached without crossing a triangle; the rest (boxed in by crossings) get per-voxel winding numbers.
    if propagate_sign(state.ravel(), cross.ravel()):  # ravel of a contiguous array: a view, updated in place
        ui = np.argwhere(state == -1)
        state[tuple(ui.T)] = _is_inside(_winding(g[ui], surface))
    return state == 1


def _resolve_leaks(surface: Surface, unsigned: np.ndarray, in_leaky: np.ndarray, state: np.ndarray, clip: float,
                   g: np.ndarray) -> None:
    """Far voxels of components whose samples disagree (they leak through a hole). Each voxel more than
    (√3/2)·2h from the surface takes the winding number at the nearest point of the coarsest power-of-two
    subgrid (stride s) that is closer to it than its distance d to the surface, s·(√3/2)·h < d (``unsigned`` is
    exact below ``clip``, a lower bound at it): no triangle lies between the two, so w is continuous from one to
    the other. Nearer voxels are left unknown (−1) for sign propagation from those, along edges that cross no
    triangle. A level whose voxels fill most of the grid (far out) has its whole subgrid evaluated and looked
    up per axis, with no index list of its millions of voxels; the others, their voxels' targets."""
    n = len(g)
    h = g[1] - g[0]
    steps = 0.5 * np.sqrt(3.0) * h * 2.0 ** np.arange(1, 16)
    steps = steps[steps < clip]
    state[in_leaky & (unsigned <= (steps[0] if len(steps) else np.inf))] = -1
    for lv in range(1, len(steps) + 1):  # stride 2**lv where steps[lv - 1] < d <= steps[lv]
        sel = in_leaky & (unsigned > steps[lv - 1])
        if lv < len(steps):
            sel &= unsigned <= steps[lv]
        count = int(np.count_nonzero(sel))
        if not count:
            continue
        s = 1 << lv
        near = np.minimum(np.rint(np.arange(n) / s).astype(np.int64) * s, n - 1)  # per axis: nearest subgrid index
        if (n // s + 1) ** 3 <= 2 * count // s**3:
            axis = np.unique(near)
            sub = g[axis]
            pts = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), -1).reshape(-1, 3)
            dense = _is_inside(_winding(pts, surface)).reshape((len(axis),) * 3)
            pos = np.searchsorted(axis, near)
            state[sel] = dense[np.ix_(pos, pos, pos)][sel]
        else:
            idx = np.nonzero(sel)
            flat = np.ravel_multi_index(tuple(near[i] for i in idx), sel.shape)
            uniq, inv = np.unique(flat, return_inverse=True)
            state[idx] = _is_inside(_winding(g[np.stack(np.unravel_index(uniq, sel.shape), -1)], surface))[inv]


def _drop_unwalled(state: np.ndarray, in_leaky: np.ndarray) -> None:
    """Inside regions of leaking components whose boundary is mostly free space, not surface, become outside:
    a hole's cap is a small part of what bounds an open box's inside, but all but two sides of the wedge that
    the winding number of two single-sided planes fills in the corner between them (a seat and its back).
    A boundary face is surface where the voxel beyond is not known yet (−1: within 2 voxels of a triangle)."""
    labels, count = ndimage.label((state == 1) & in_leaky)
    if not count:
        return
    walled = np.zeros(count + 1)
    total = np.zeros(count + 1)
    near = state == -1
    for axis in range(3):  # the faces between each voxel and its next along the axis
        lo = (slice(None),) * axis + (slice(None, -1),)
        hi = (slice(None),) * axis + (slice(1, None),)
        a, b = labels[lo], labels[hi]
        differ = a != b
        for own, wall in ((a, near[hi]), (b, near[lo])):
            face = differ & (own > 0)
            total += np.bincount(own[face], minlength=count + 1)
            walled += np.bincount(own[face & wall], minlength=count + 1)
    drop = walled < _WALLED * total
    drop[0] = False
    state[drop[labels]] = 0


def compute_tsdf(mesh: trimesh.Trimesh, resolution: int = 256, clip: float = DEFAULT_CLIP,
                 interior: Interior = "faces", shell: float | None = None) -> np.ndarray:
    """float32 (N,N,N) TSDF, negative inside, clipped to ±clip; the mesh should be normalised first.
    ``interior``: inside, the distance to the nearest face ("faces") or a bound of the distance to the
    visible surface that ignores faces hidden in the solid ("visible"; see the module docstring).
    ``shell``: half-thickness in voxels of the solid given to surface that bounds no inside on the grid
    (None: :data:`SHELL`; 0: none, the winding number's inside alone)."""
    if interior not in INTERIORS:
        raise ValueError(f"interior must be one of {INTERIORS}, not {interior!r}")
    if resolution < 8:
        raise ValueError("resolution must be at least 8")
    from wavediff.models.representation.narrowband import band_of_triangles, band_unsigned, cover, loose_triangles

    v, f = _mesh_arrays(mesh)
    unsigned, cross = band_unsigned(v, f, resolution, clip)
    inside = _sign_inside(winding_surface(v, f), unsigned, cross, clip)
    depth = interior_to_visible(unsigned, inside, clip) if interior == "visible" else unsigned
    sdf = np.where(inside, -depth, unsigned).astype(np.float32, copy=False)
    shell = SHELL if shell is None else shell
    loose = loose_triangles(v, f, inside, _REACH) if shell > 0 else np.empty((0, 9))
    if len(loose):
        h = 2.0 / (resolution - 1)
        t = shell * h
        near = band_of_triangles(loose, resolution, clip + t)
        # The union with the loose surface's shell (a plate for a plane); below t = (√3/2)h a part could fall
        # between voxels, so its nearest ones are marked inside.
        plate = np.where(near < np.float32(clip + t), near - np.float32(t), np.float32(clip))
        sdf = np.ascontiguousarray(np.minimum(sdf, plate), dtype=np.float32)
        if shell < 0.5 * np.sqrt(3.0):
            cover(loose, sdf, -0.5 * t)
    return sdf.astype(np.float32, copy=False)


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
