"""Exact unsigned point-to-mesh distance by brute force: the independent reference that TSDF accuracy
is measured against (tests and ``benchmarks/bench_tsdf.py``). O(points × triangles): small inputs only."""

from __future__ import annotations

import numpy as np
import trimesh


def brute_force_distance(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Independent exact point-triangle distance (Ericson's region test, vectorised over triangles)."""
    tri = mesh.triangles
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    out = np.empty(len(points))
    for i, p in enumerate(points):
        ab, ac, ap = b - a, c - a, p - a
        d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
        bp, cp = p - b, p - c
        d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
        d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        denom = np.where(va + vb + vc == 0, 1e-30, va + vb + vc)
        v, w = vb / denom, vc / denom
        q = a + ab * v[:, None] + ac * w[:, None]  # interior projection
        # edges and vertices: clamp to each edge and keep the best candidate
        cands = [q]
        for s, e in ((a, b), (b, c), (c, a)):
            se = e - s
            t = np.clip(((p - s) * se).sum(1) / np.maximum((se * se).sum(1), 1e-30), 0, 1)
            cands.append(s + se * t[:, None])
        inside = (va >= 0) & (vb >= 0) & (vc >= 0)
        dist = [np.where(inside, np.linalg.norm(cands[0] - p, axis=1), np.inf)]
        dist += [np.linalg.norm(cc - p, axis=1) for cc in cands[1:]]
        out[i] = np.min(dist)
    return out
