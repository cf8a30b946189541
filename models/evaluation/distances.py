"""Chamfer distance (CD) and exact Earth Mover's distance (EMD) between point clouds.

Conventions (stated once here and in docs/evaluation.md, so numbers compare with PointFlow-style tables):

- ``CD(a, b) = mean_i min_j |a_i - b_j|² + mean_j min_i |a_i - b_j|²``: squared Euclidean distances, the
  *sum* (not the average) of the two one-sided means. Raw units; tables print CD × 10³.
- ``EMD(a, b) = min over bijections φ of mean_i |a_i - b_φ(i)|``: Euclidean (not squared) distances, equal
  sizes only, solved *exactly* as an assignment problem (POT's network simplex with unit masses, whose
  optimum is a permutation; scipy's ``linear_sum_assignment`` if POT does not report optimality).
  PointFlow's CUDA ``match_cost`` is an approximation of the same quantity, slightly above the optimum.

Nearest neighbours come from scipy KD-trees in float64 (exact) on CPU, or from batched brute force in
torch (float32 search, float64 re-evaluation of the chosen neighbours) where a GPU makes that faster.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from wavediff.models.evaluation.parallel import Clouds, PairKernel, fill_matrix, pair_indices, run_paired, run_pairs

CD_BACKENDS = ("auto", "kdtree", "torch")
_EMD_MAX_ITER = 100_000_000  # network-simplex pivots; 2048-point problems need ~1e6


def as_cloud(points: object) -> np.ndarray:
    """One (N, 3) float64 cloud from an array or a (CPU or GPU) torch tensor; rejects NaN/Inf."""
    if hasattr(points, "detach"):
        points = points.detach().cpu().numpy()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"expected a non-empty (N, 3) point cloud, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("point cloud has NaN or infinite coordinates")
    return pts


def as_clouds(stack: object) -> np.ndarray | list[np.ndarray]:
    """An (M, N, 3) stack (array or tensor) stays a float32 array; a list of (N_i, 3) clouds stays a list."""
    if hasattr(stack, "detach"):
        stack = stack.detach().cpu().numpy()
    if isinstance(stack, np.ndarray):
        if stack.ndim != 3 or stack.shape[2] != 3 or stack.shape[1] == 0:
            raise ValueError(f"expected an (M, N, 3) stack of point clouds, got shape {stack.shape}")
        if not np.isfinite(stack).all():
            raise ValueError("point clouds have NaN or infinite coordinates")
        return np.ascontiguousarray(stack, dtype=np.float32)
    return [as_cloud(p).astype(np.float32) for p in stack]  # type: ignore[union-attr]


def _cd_from_trees(a: np.ndarray, tree_a: cKDTree, b: np.ndarray, tree_b: cKDTree) -> float:
    d_ab, _ = tree_b.query(a, k=1)
    d_ba, _ = tree_a.query(b, k=1)
    return float(np.mean(d_ab * d_ab) + np.mean(d_ba * d_ba))


def chamfer_distance(a: object, b: object) -> float:
    """CD between two clouds (sizes may differ): squared distances, sum of the two one-sided means."""
    pa, pb = as_cloud(a), as_cloud(b)
    return _cd_from_trees(pa, cKDTree(pa), pb, cKDTree(pb))


def emd(a: object, b: object) -> float:
    """Exact EMD between two clouds of equal size: mean Euclidean distance of the optimal bijection."""
    pa, pb = as_cloud(a), as_cloud(b)
    if len(pa) != len(pb):
        raise ValueError(f"EMD needs equal-size point sets, got {len(pa)} and {len(pb)}")
    cost = cdist(pa, pb)
    return _assignment_cost(cost) / len(pa)


def _assignment_cost(cost: np.ndarray) -> float:
    """Minimum total cost of a perfect matching on a square cost matrix (exact)."""
    import ot

    ones = np.ones(len(cost))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # POT warns instead of failing; result_code below is checked
        value, log = ot.emd2(ones, ones, cost, numItermax=_EMD_MAX_ITER, log=True)
    if log.get("result_code") == 1:  # OPTIMAL
        return float(value)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].sum())


def _cd_pair(kernel: PairKernel, i: int, j: int) -> float:
    return chamfer_distance(kernel.a[i], kernel.b[j])


def morton_order(points: np.ndarray, bits: int = 10) -> np.ndarray:
    """Permutation putting points in Z-order (Morton code on a 2^bits grid over their bounding box):
    consecutive KD-tree queries then walk nearby leaves, which is ~1.4x faster than random order."""
    lo = points.min(axis=0)
    q = ((points - lo) / max(float(np.ptp(points, axis=0).max()), 1e-300) * (2**bits - 1)).astype(np.int64)
    code = np.zeros(len(points), dtype=np.int64)
    for bit in range(bits):
        for axis in range(3):
            code |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable")


def one_sided_chamfer(queries: Clouds, targets: Clouds, *, workers: int = 1,
                      bar: object | None = None) -> np.ndarray:
    """M[i, j] = mean over q in queries[i] of min over t in targets[j] of |q - t|² (exact, float64).

    One KD-tree per target answers the points of *all* query clouds in one call (Z-ordered, and spread
    over ``workers`` threads by scipy), so trees are built once and no process pool is needed.
    """
    sizes = np.array([len(q) for q in queries])
    allq = np.concatenate([np.asarray(q, dtype=np.float64) for q in queries])
    order = morton_order(allq)
    allq = allq[order]
    owner = np.repeat(np.arange(len(queries)), sizes)[order]
    out = np.empty((len(queries), len(targets)), dtype=np.float64)
    for j, target in enumerate(targets):
        dist, _ = cKDTree(np.asarray(target, dtype=np.float64)).query(allq, k=1, workers=workers)
        out[:, j] = np.bincount(owner, weights=dist * dist, minlength=len(queries)) / sizes
        if bar is not None:
            bar.update(1)  # type: ignore[attr-defined]
    return out


def _pairwise_chamfer_kdtree(a: Clouds, b: Clouds | None, *, workers: int, progress: bool) -> np.ndarray:
    from tqdm import tqdm

    total = len(a) if b is None else len(a) + len(b)
    with tqdm(total=total, desc="CD", unit="shape", disable=not progress, smoothing=0.05) as bar:
        if b is None:
            m = one_sided_chamfer(a, a, workers=workers, bar=bar)
            out = m + m.T
            np.fill_diagonal(out, 0.0)
            return out
        return one_sided_chamfer(a, b, workers=workers, bar=bar) + one_sided_chamfer(
            b, a, workers=workers, bar=bar).T


def _emd_pair(kernel: PairKernel, i: int, j: int) -> float:
    return emd(kernel.a[i], kernel.b[j])


def _check_emd_sizes(a: Clouds, b: Clouds | None) -> None:
    sizes = {len(p) for p in a} | ({len(p) for p in b} if b is not None else set())
    if len(sizes) > 1:
        raise ValueError(f"EMD needs every cloud to have the same number of points, found {sorted(sizes)}")


def pairwise_chamfer(A: object, B: object | None = None, chunk: int = 8, *, backend: str = "auto",
                     device: str = "cpu", workers: int = 1, progress: bool = False) -> np.ndarray:
    """(len(A), len(B)) matrix of CD; ``B`` None computes A × A from its upper triangle (diagonal 0).

    ``backend``: ``kdtree`` (exact, float64, the CPU default; ``workers`` query threads), ``torch``
    (batched brute force of ``chunk`` pairs at a time on ``device``; ``auto`` picks it for CUDA).
    """
    if backend not in CD_BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {CD_BACKENDS}")
    a = as_clouds(A)
    b = None if B is None or B is A else as_clouds(B)
    if backend == "auto":
        backend = "torch" if str(device).startswith("cuda") else "kdtree"
    if backend == "torch":
        return _pairwise_chamfer_torch(a, b, chunk=chunk, device=device, progress=progress)
    return _pairwise_chamfer_kdtree(a, b, workers=workers, progress=progress)


def pairwise_emd(A: object, B: object | None = None, workers: int = 1, *,
                 progress: bool = False) -> np.ndarray:
    """(len(A), len(B)) matrix of exact EMD; ``B`` None computes A × A (upper triangle, diagonal 0).

    About 1 s per 2048-point pair per core: use ``workers`` processes and ``progress`` for the ETA.
    """
    a = as_clouds(A)
    b = None if B is None or B is A else as_clouds(B)
    _check_emd_sizes(a, b)
    return run_pairs(a, b, _emd_pair, workers=workers, block=1, progress=progress, desc="EMD")


def _pairwise_chamfer_torch(a: Clouds, b: Clouds | None, *, chunk: int, device: str,
                            progress: bool) -> np.ndarray:
    """Brute force on ``chunk`` pairs at once: |a|² + |b|² - 2ab in float32 finds each nearest neighbour,
    whose squared distance is then recomputed exactly (float64), so identical clouds give exactly 0."""
    import torch
    from tqdm import tqdm

    def stack(clouds: Clouds) -> torch.Tensor:
        if not isinstance(clouds, np.ndarray):
            sizes = {len(p) for p in clouds}
            if len(sizes) > 1:
                raise ValueError("the torch backend needs equal-size clouds; use backend='kdtree'")
            clouds = np.stack(clouds)
        return torch.as_tensor(np.asarray(clouds, dtype=np.float32), device=device)

    ta = stack(a)
    tb = ta if b is None else stack(b)
    na, nb = (ta * ta).sum(-1), (tb * tb).sum(-1)
    pairs = pair_indices(len(ta), None if b is None else len(tb))
    values = np.empty(len(pairs), dtype=np.float64)
    step = max(1, int(chunk))
    with torch.no_grad(), tqdm(total=len(pairs), desc="CD", unit="pair", disable=not progress) as bar:
        for s in range(0, len(pairs), step):
            idx = torch.as_tensor(pairs[s: s + step], device=device)
            i, j = idx[:, 0], idx[:, 1]
            x, y = ta[i], tb[j]
            d = torch.baddbmm(nb[j][:, None, :], x, y.transpose(1, 2), alpha=-2.0)
            d += na[i][:, :, None]
            nn_y = torch.gather(y, 1, d.argmin(dim=2)[..., None].expand(-1, -1, 3))
            nn_x = torch.gather(x, 1, d.argmin(dim=1)[..., None].expand(-1, -1, 3))
            x64, y64 = x.double(), y.double()
            cd = ((x64 - nn_y.double()) ** 2).sum(-1).mean(1) + ((y64 - nn_x.double()) ** 2).sum(-1).mean(1)
            values[s: s + len(idx)] = cd.cpu().numpy()
            bar.update(len(idx))
    return fill_matrix(values, pairs, len(ta), None if b is None else len(tb))


def paired_distances(a: Sequence[np.ndarray] | np.ndarray, b: Sequence[np.ndarray] | np.ndarray,
                     metric: str, *, workers: int = 1, progress: bool = False) -> np.ndarray:
    """``metric`` ('cd' or 'emd') between a[k] and b[k] for every k (inversion: input vs reconstruction)."""
    if len(a) != len(b):
        raise ValueError(f"{len(a)} inputs but {len(b)} outputs")
    fn = {"cd": _cd_pair, "emd": _emd_pair}.get(metric)
    if fn is None:
        raise ValueError(f"unknown metric {metric!r}; choose 'cd' or 'emd'")
    ca, cb = as_clouds(a), as_clouds(b)
    if metric == "emd":
        for k, (p, q) in enumerate(zip(ca, cb, strict=True)):
            if len(p) != len(q):
                raise ValueError(f"EMD needs equal sizes; pair {k} has {len(p)} and {len(q)} points")
    return run_paired(ca, cb, fn, workers=workers, progress=progress, desc=metric.upper())
