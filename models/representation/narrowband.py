"""Exact narrow-band unsigned distance on a regular grid, by hierarchical triangle culling (numba).

Why not one AABB-tree query per voxel (libigl, the first version): at 256³ a furniture mesh has
several million voxels within the clip distance, and a tree descent per voxel (~1.5 µs) dominated the
TSDF. Here the grid is cut into 16³ blocks and those into 4³ sub-blocks; each level keeps only the
triangles that can be the closest one of some voxel of the block *and* closer than ``clip``, so each
voxel is measured against a handful of triangles with a branch-light point–triangle routine.

Culling rule (exact, from the 1-Lipschitz property of the distance): for a block with centre c and
half-diagonal r, a voxel p in the block with d(p) < clip has its closest triangle t* at
dist(c, t*) ≤ |c − p| + d(p) ≤ r + min(d(c) + r, clip). Triangles farther than that bound from c are
dropped; a block with d(c) ≥ clip + r holds no band voxel at all. Voxels whose candidates are all
≥ clip away get ``clip``, which is what the truncation wants.

Written by hand because no maintained package offers a truncated, grid-structured distance query:
libigl, trimesh and point-cloud-utils answer arbitrary point sets (one tree descent each), and
Open3D's Embree scene would add a very large dependency to the worker for the same result.
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit, prange

# numba's default (workqueue) threading layer aborts on concurrent parallel calls from two Python
# threads; one call at a time per process, each already using every core.
_LOCK = threading.Lock()
_OUTER = 16
_INNER = 4


@njit(cache=True, inline="always", error_model="numpy")
def _seg_dist2(px, py, pz, ax, ay, az, bx, by, bz) -> float:
    """Squared distance from p to segment ab (a point when a = b)."""
    ux, uy, uz = bx - ax, by - ay, bz - az
    uu = ux * ux + uy * uy + uz * uz
    t = 0.0 if uu <= 0.0 else min(1.0, max(0.0, ((px - ax) * ux + (py - ay) * uy + (pz - az) * uz) / uu))
    qx, qy, qz = px - ax - t * ux, py - ay - t * uy, pz - az - t * uz
    return qx * qx + qy * qy + qz * qz


@njit(cache=True, inline="always", error_model="numpy")
def _tri_dist2(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz) -> float:
    """Squared distance from p to triangle abc (Ericson, Real-Time Collision Detection §5.1.5); a
    zero-area triangle (common in real files) is measured as its three edges."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return apx * apx + apy * apy + apz * apz
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bpx * bpx + bpy * bpy + bpz * bpz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3) if d1 > d3 else 0.0
        qx, qy, qz = apx - v * abx, apy - v * aby, apz - v * abz
        return qx * qx + qy * qy + qz * qz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cpx * cpx + cpy * cpy + cpz * cpz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6) if d2 > d6 else 0.0
        qx, qy, qz = apx - w * acx, apy - w * acy, apz - w * acz
        return qx * qx + qy * qy + qz * qz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6)) if (d4 - d3) + (d5 - d6) > 0.0 else 0.0
        qx, qy, qz = bpx - w * (cx - bx), bpy - w * (cy - by), bpz - w * (cz - bz)
        return qx * qx + qy * qy + qz * qz
    if va + vb + vc <= 0.0:  # degenerate: no interior, only edges
        return min(_seg_dist2(px, py, pz, ax, ay, az, bx, by, bz), _seg_dist2(px, py, pz, bx, by, bz, cx, cy, cz),
                   _seg_dist2(px, py, pz, cx, cy, cz, ax, ay, az))
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    qx, qy, qz = apx - abx * v - acx * w, apy - aby * v - acy * w, apz - abz * v - acz * w
    return qx * qx + qy * qy + qz * qz


@njit(cache=True, inline="always", error_model="numpy")
def _dist2(p0, p1, p2, tri, t) -> float:
    return _tri_dist2(p0, p1, p2, tri[t, 0], tri[t, 1], tri[t, 2], tri[t, 3], tri[t, 4], tri[t, 5],
                      tri[t, 6], tri[t, 7], tri[t, 8])


@njit(cache=True, inline="always", error_model="numpy")
def _crosses(p0, p1, p2, q0, q1, q2, tri, t) -> bool:
    """Whether segment pq meets triangle t (Möller–Trumbore, inflated by a tolerance: in doubt, yes)."""
    eps = 1e-9
    ax, ay, az = tri[t, 0], tri[t, 1], tri[t, 2]
    e1x, e1y, e1z = tri[t, 3] - ax, tri[t, 4] - ay, tri[t, 5] - az
    e2x, e2y, e2z = tri[t, 6] - ax, tri[t, 7] - ay, tri[t, 8] - az
    dx, dy, dz = q0 - p0, q1 - p1, q2 - p2
    px, py, pz = dy * e2z - dz * e2y, dz * e2x - dx * e2z, dx * e2y - dy * e2x
    det = e1x * px + e1y * py + e1z * pz
    sx, sy, sz = p0 - ax, p1 - ay, p2 - az
    nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    if nn <= 0.0:  # a zero-area triangle separates nothing
        return False
    dd = np.sqrt(dx * dx + dy * dy + dz * dz)
    if abs(det) <= eps * nn * dd:  # parallel to the plane: it meets the triangle only if it lies in it
        return abs(sx * nx + sy * ny + sz * nz) <= eps * nn
    inv = 1.0 / det
    u = (sx * px + sy * py + sz * pz) * inv
    if u < -eps or u > 1.0 + eps:
        return False
    qx, qy, qz = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
    v = (dx * qx + dy * qy + dz * qz) * inv
    if v < -eps or u + v > 1.0 + eps:
        return False
    s = (e2x * qx + e2y * qy + e2z * qz) * inv
    return -eps <= s <= 1.0 + eps


@njit(cache=True, error_model="numpy")
def _cull(c0, c1, c2, r, clip, reach, tri, cand, n_cand, out) -> int:
    """Write into ``out`` the candidates that can be the closest triangle of a band voxel of the block,
    and every triangle within ``reach`` of one of its voxels (for the edge-crossing tests)."""
    d2 = np.empty(n_cand)
    best = np.inf
    for i in range(n_cand):
        d2[i] = _dist2(c0, c1, c2, tri, cand[i])
        best = min(best, d2[i])
    dc = np.sqrt(best)
    if dc >= max(clip, reach) + r:
        return 0
    bound = r + max(min(dc + r, clip), reach)
    bound2 = bound * bound
    k = 0
    for i in range(n_cand):
        if d2[i] <= bound2:
            out[k] = cand[i]
            k += 1
    return k


@njit(cache=True, parallel=True, error_model="numpy")
def _band(tri, g, clip):
    n = g.shape[0]
    h = g[1] - g[0]
    out = np.full((n, n, n), clip, dtype=np.float32)
    # Bit e of cross[i,j,k] (e = 2·axis + (0: −, 1: +)) is set when the edge to that 6-neighbour meets
    # the surface; filled only for shell voxels (d ≤ h/2), the only ones a crossing can touch.
    cross = np.zeros((n, n, n), dtype=np.uint8)
    shell2 = (0.5 * h) ** 2
    nt = tri.shape[0]
    nb = (n + _OUTER - 1) // _OUTER
    everything = np.arange(nt)
    for blk in prange(nb * nb * nb):
        bi, bj, bk = blk // (nb * nb), (blk // nb) % nb, blk % nb
        i0, j0, k0 = bi * _OUTER, bj * _OUTER, bk * _OUTER
        i1, j1, k1 = min(i0 + _OUTER, n), min(j0 + _OUTER, n), min(k0 + _OUTER, n)
        r = 0.5 * h * np.sqrt((i1 - i0 - 1) ** 2 + (j1 - j0 - 1) ** 2 + (k1 - k0 - 1) ** 2)
        outer = np.empty(nt, dtype=np.int64)
        m = _cull(0.5 * (g[i0] + g[i1 - 1]), 0.5 * (g[j0] + g[j1 - 1]), 0.5 * (g[k0] + g[k1 - 1]), r, clip, h,
                  tri, everything, nt, outer)
        if m == 0:
            continue
        inner = np.empty(m, dtype=np.int64)
        for si in range(i0, i1, _INNER):
            for sj in range(j0, j1, _INNER):
                for sk in range(k0, k1, _INNER):
                    ei, ej, ek = min(si + _INNER, i1), min(sj + _INNER, j1), min(sk + _INNER, k1)
                    rs = 0.5 * h * np.sqrt((ei - si - 1) ** 2 + (ej - sj - 1) ** 2 + (ek - sk - 1) ** 2)
                    q = _cull(0.5 * (g[si] + g[ei - 1]), 0.5 * (g[sj] + g[ej - 1]), 0.5 * (g[sk] + g[ek - 1]),
                              rs, clip, h, tri, outer, m, inner)
                    if q == 0:
                        continue
                    for i in range(si, ei):
                        for j in range(sj, ej):
                            for k in range(sk, ek):
                                best = clip * clip
                                for c in range(q):
                                    best = min(best, _dist2(g[i], g[j], g[k], tri, inner[c]))
                                out[i, j, k] = np.sqrt(best)
                                if best <= shell2:
                                    cross[i, j, k] = _edge_mask(g, i, j, k, tri, inner, q)
    return out, cross


@njit(cache=True, error_model="numpy")
def _edge_mask(g, i, j, k, tri, cand, q) -> np.uint8:
    """6-bit mask of the edges from voxel (i,j,k) to its neighbours that meet a candidate triangle.

    The sub-block's candidates hold every triangle within h of its voxels (``_cull``'s ``reach``), so
    no crossing is missed.
    """
    n = g.shape[0]
    mask = 0
    idx = (i, j, k)
    for axis in range(3):
        for side in range(2):
            m = idx[axis] + (1 if side else -1)
            if m < 0 or m >= n:
                continue
            q0 = g[m] if axis == 0 else g[i]
            q1 = g[m] if axis == 1 else g[j]
            q2 = g[m] if axis == 2 else g[k]
            for c in range(q):
                if _crosses(g[i], g[j], g[k], q0, q1, q2, tri, cand[c]):
                    mask |= 1 << (2 * axis + side)
                    break
    return np.uint8(mask)


def _triangles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[np.asarray(faces)].reshape(-1, 9))


def band_unsigned(vertices: np.ndarray, faces: np.ndarray, n: int, clip: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact unsigned distance on ``linspace(-1,1,n)³`` ('ij'), clipped at ``clip`` (float32), and the
    uint8 edge-crossing masks of the shell voxels (see ``_band``)."""
    if n < 2:
        raise ValueError("need at least 2 samples per axis")
    with _LOCK:
        return _band(_triangles(vertices, faces), np.linspace(-1.0, 1.0, n), float(clip))


@njit(cache=True, inline="always", error_model="numpy")
def _open(cross, a, b, e) -> bool:
    """No crossing on the edge a→b: neither a's bit e nor b's opposite bit (0 unless b is in the shell)."""
    return not ((cross[a] >> e) & 1) and not ((cross[b] >> (e ^ 1)) & 1)


@njit(cache=True, inline="always", error_model="numpy")
def _neighbour(a, e, n) -> int:
    """Flat index of voxel a's 6-neighbour in direction e (bit layout of ``cross``), or -1 off the grid."""
    axis, step = e // 2, (1 if e & 1 else -1)
    c = (a // (n * n), (a // n) % n, a % n)[axis] + step
    if c < 0 or c >= n:
        return -1
    return a + step * (n * n, n, 1)[axis]


@njit(cache=True, error_model="numpy")
def propagate_sign(state, cross) -> int:
    """Give each unresolved shell voxel the sign of a neighbour it reaches without crossing the surface.

    ``state`` (flat int8 view of the grid): 0 outside / 1 inside (resolved sources), -1 unresolved shell
    voxel, -2 not a source (e.g. a far voxel of a leaking component). Along a segment that meets no
    triangle the winding number is continuous, so for a closed surface it keeps its integer value: the
    sign carries over exactly. Resolved shell voxels are marked 2 + sign while in the queue, then
    written back as 0/1. Returns how many shell voxels stayed unresolved (the caller evaluates those).
    """
    n = round(state.shape[0] ** (1.0 / 3.0))
    queue = np.empty(np.count_nonzero(state == -1), dtype=np.int64)
    head = tail = 0
    for a in range(state.shape[0]):
        if state[a] != -1:
            continue
        for e in range(6):
            b = _neighbour(a, e, n)
            if b >= 0 and 0 <= state[b] <= 1 and _open(cross, a, b, e):
                state[a] = 2 + state[b]
                queue[tail] = a
                tail += 1
                break
    while head < tail:
        a = queue[head]
        head += 1
        for e in range(6):
            b = _neighbour(a, e, n)
            if b >= 0 and state[b] == -1 and _open(cross, b, a, e ^ 1):
                state[b] = state[a]
                queue[tail] = b
                tail += 1
    left = 0
    for a in range(state.shape[0]):
        if state[a] >= 2:
            state[a] -= 2
        elif state[a] == -1:
            left += 1
    return left


@njit(cache=True, error_model="numpy")
def component_samples(labels, counts, k):
    """Up to k voxels per component (labels 1..), at evenly spaced ranks in flat order: deterministic
    and spread through the component. Returns (flat indices, owning labels)."""
    n_comp = counts.shape[0] - 1
    take = np.minimum(counts, k)
    take[0] = 0
    offsets = np.zeros(n_comp + 2, dtype=np.int64)
    for c in range(1, n_comp + 1):
        offsets[c + 1] = offsets[c] + take[c]
    picks = np.empty(offsets[-1], dtype=np.int64)
    owners = np.empty(offsets[-1], dtype=np.int64)
    seen = np.zeros(n_comp + 1, dtype=np.int64)
    got = np.zeros(n_comp + 1, dtype=np.int64)
    for a in range(labels.shape[0]):
        c = labels[a]
        if c == 0:
            continue
        j = got[c]
        if j < take[c] and seen[c] == ((2 * j + 1) * counts[c]) // (2 * take[c]):
            picks[offsets[c] + j] = a
            owners[offsets[c] + j] = c
            got[c] = j + 1
        seen[c] += 1
    return picks, owners



@njit(cache=True, inline="always", error_model="numpy")
def _lattice_size(tri, t, h, n) -> int:
    """Subdivisions of triangle t's lattice (points about a voxel apart), 0 for a zero-area triangle."""
    ax, ay, az = tri[t, 0], tri[t, 1], tri[t, 2]
    ux, uy, uz = tri[t, 3] - ax, tri[t, 4] - ay, tri[t, 5] - az
    vx, vy, vz = tri[t, 6] - ax, tri[t, 7] - ay, tri[t, 8] - az
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    if nx * nx + ny * ny + nz * nz <= 0.0:
        return 0
    longest = max(np.sqrt(ux * ux + uy * uy + uz * uz), np.sqrt(vx * vx + vy * vy + vz * vz),
                  np.sqrt((vx - ux) ** 2 + (vy - uy) ** 2 + (vz - uz) ** 2))
    return min(max(1, int(np.ceil(longest / h))), 4 * n)


@njit(cache=True, inline="always", error_model="numpy")
def _nearest_voxel(tri, t, a, b, g, h, n, axis) -> int:
    """Index along ``axis`` of the voxel nearest to the point a·(v1 − v0) + b·(v2 − v0) + v0 of triangle t."""
    x = tri[t, axis] + a * (tri[t, 3 + axis] - tri[t, axis]) + b * (tri[t, 6 + axis] - tri[t, axis])
    return min(n - 1, max(0, int(np.floor((x - g[0]) / h + 0.5))))


@njit(cache=True, parallel=True, error_model="numpy")
def _loose(tri, g, inside, reach):
    """Per triangle: 0 when every point of its lattice has an inside voxel within ``reach``, 1 when none has,
    2 when some have (zero-area triangles: 0)."""
    n = g.shape[0]
    h = g[1] - g[0]
    out = np.zeros(tri.shape[0], dtype=np.int8)
    for t in prange(tri.shape[0]):
        m = _lattice_size(tri, t, h, n)
        if m == 0:  # zero area: no surface to lose
            continue
        shown = lost = 0
        for i in range(m + 1):
            for j in range(m + 1 - i):
                c0 = _nearest_voxel(tri, t, i / m, j / m, g, h, n, 0)
                c1 = _nearest_voxel(tri, t, i / m, j / m, g, h, n, 1)
                c2 = _nearest_voxel(tri, t, i / m, j / m, g, h, n, 2)
                found = False
                for p in range(max(0, c0 - reach), min(n, c0 + reach + 1)):
                    for q in range(max(0, c1 - reach), min(n, c1 + reach + 1)):
                        for r in range(max(0, c2 - reach), min(n, c2 + reach + 1)):
                            if inside[p, q, r]:
                                found = True
                                break
                        if found:
                            break
                    if found:
                        break
                if found:
                    shown += 1
                else:
                    lost += 1
        out[t] = 0 if lost == 0 else (1 if shown == 0 else 2)
    return out


@njit(cache=True, error_model="numpy")
def _cover(tri, g, sdf, value):
    n = g.shape[0]
    h = g[1] - g[0]
    for t in range(tri.shape[0]):
        m = _lattice_size(tri, t, h, n)
        if m == 0:
            continue
        for i in range(m + 1):
            for j in range(m + 1 - i):
                c0 = _nearest_voxel(tri, t, i / m, j / m, g, h, n, 0)
                c1 = _nearest_voxel(tri, t, i / m, j / m, g, h, n, 1)
                c2 = _nearest_voxel(tri, t, i / m, j / m, g, h, n, 2)
                if sdf[c0, c1, c2] >= 0.0:
                    sdf[c0, c1, c2] = min(sdf[c0, c1, c2], value)


def loose_faces(vertices: np.ndarray, faces: np.ndarray, inside: np.ndarray, reach: int) -> np.ndarray:
    """Faces with a point (on a lattice about one voxel fine) that has no inside voxel within ``reach``
    voxels (∞-norm, around its nearest voxel): surface that the inside mask does not show, because it bounds
    no inside (a sheet, an open shell) or one thinner than the grid. Zero-area faces are never loose."""
    return _loose_codes(_triangles(vertices, faces), inside, reach) > 0


def loose_triangles(vertices: np.ndarray, faces: np.ndarray, inside: np.ndarray, reach: int) -> np.ndarray:
    """The loose surface (:func:`loose_faces`) as (k, 9) triangles: loose faces whole, and of a face loose only in
    part (an open box's side near its mouth), the pieces about a voxel wide that are loose, so that the shell
    thickens the surface only where the inside does not show it."""
    tri = _triangles(vertices, faces)
    code = _loose_codes(tri, inside, reach)
    h = 2.0 / (inside.shape[0] - 1)
    pieces = subdivide(tri[code == 2], h)
    pieces = pieces[_loose_codes(pieces, inside, reach) > 0]
    return np.ascontiguousarray(np.vstack([tri[code == 1], pieces]))


def _loose_codes(tri: np.ndarray, inside: np.ndarray, reach: int) -> np.ndarray:
    with _LOCK:
        return _loose(tri, np.linspace(-1.0, 1.0, inside.shape[0]), np.ascontiguousarray(inside), int(reach))


def subdivide(tri: np.ndarray, h: float) -> np.ndarray:
    """(k, 9) triangles each cut into m² similar ones, m = ⌈longest edge / h⌉ (at most 64)."""
    out = [np.empty((0, 9))]
    corner = tri.reshape(-1, 3, 3)
    longest = np.max(np.linalg.norm(corner - np.roll(corner, 1, axis=1), axis=2), axis=1)
    ms = np.clip(np.ceil(longest / h), 1, 64).astype(np.int64)
    for m in np.unique(ms):
        i, j = (x.ravel() for x in np.meshgrid(np.arange(m), np.arange(m), indexing="ij"))
        up, down = i + j <= m - 1, i + j <= m - 2  # the pieces pointing like the triangle, and the others
        piece = np.concatenate([np.stack([i, j, i + 1, j, i, j + 1], -1)[up],
                                np.stack([i + 1, j, i + 1, j + 1, i, j + 1], -1)[down]]).reshape(-1, 3, 2) / m
        a = corner[ms == m, 0][:, None, None]
        u = (corner[ms == m, 1] - corner[ms == m, 0])[:, None, None]
        w = (corner[ms == m, 2] - corner[ms == m, 0])[:, None, None]
        out.append((a + piece[None, :, :, :1] * u + piece[None, :, :, 1:] * w).reshape(-1, 9))
    return np.ascontiguousarray(np.vstack(out))


def band_of_triangles(tri: np.ndarray, n: int, clip: float) -> np.ndarray:
    """:func:`band_unsigned`'s distance to (k, 9) triangles (no crossing masks wanted)."""
    with _LOCK:
        return _band(np.ascontiguousarray(tri, dtype=np.float64), np.linspace(-1.0, 1.0, n), float(clip))[0]


def cover(tri: np.ndarray, sdf: np.ndarray, value: float) -> None:
    """Set to ``value`` (< 0) every voxel of ``sdf`` (in place, C-contiguous) that is nearest to a point of the
    (k, 9) triangles' lattices and not yet inside: a part smaller than the grid keeps a voxel, wherever it falls."""
    _cover(np.ascontiguousarray(tri, dtype=np.float64), np.linspace(-1.0, 1.0, sdf.shape[0]), sdf, float(value))
