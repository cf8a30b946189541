"""Generation metrics in the PointFlow protocol (MMD, COV, 1-NNA) and inversion metrics.

Given distance matrices between a generated set G and a reference set R (any distance: CD or EMD):

- ``MMD`` = mean over r ∈ R of min over g ∈ G of D(g, r)   (fidelity; raw distance units).
- ``COV`` = |{argmin_r D(g, r) : g ∈ G}| / |R|              (diversity; a fraction in [0, 1]).
- ``1-NNA``: leave-one-out 1-nearest-neighbour classification of G ∪ R into its two sets; the
  fraction classified correctly, in [0, 1] (0.5 is ideal; 1 means the sets are separable; below 0.5
  means generated shapes sit on top of reference shapes, i.e. memorisation).

Ties (equal distances) go to the lowest index (numpy ``argmin``; torch ``min`` documents the same),
with the union ordered reference first, then generated — the layout of PointFlow's ``knn``. So when every
shape is identical, 1-NNA is exactly |R| / (|R| + |G|) (0.5 for equal sizes) and COV is 1 / |R|.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from wavediff.models.evaluation.distances import pairwise_chamfer, pairwise_emd
from wavediff.models.evaluation.sampling import NormalizeMode, normalize_points

METRICS = ("cd", "emd")


def mmd_cov(d_gr: np.ndarray) -> tuple[float, float]:
    """(MMD, COV) from the (|G|, |R|) generated-to-reference distance matrix."""
    d = np.asarray(d_gr, dtype=np.float64)
    if d.ndim != 2 or 0 in d.shape:
        raise ValueError(f"expected a non-empty (|G|, |R|) matrix, got shape {d.shape}")
    mmd = float(d.min(axis=0).mean())
    cov = float(len(np.unique(d.argmin(axis=1)))) / d.shape[1]
    return mmd, cov


def one_nna(d_rr: np.ndarray, d_gr: np.ndarray, d_gg: np.ndarray) -> float:
    """1-NN accuracy over R ∪ G (reference first), self excluded, ties to the lowest index."""
    d_rr, d_gr, d_gg = (np.asarray(m, dtype=np.float64) for m in (d_rr, d_gr, d_gg))
    n_r, n_g = len(d_rr), len(d_gg)
    if d_gr.shape != (n_g, n_r) or d_rr.shape != (n_r, n_r) or d_gg.shape != (n_g, n_g):
        raise ValueError(f"inconsistent shapes {d_rr.shape}, {d_gr.shape}, {d_gg.shape}")
    if n_r + n_g < 2:
        raise ValueError("1-NNA needs at least two shapes")
    full = np.block([[d_rr, d_gr.T], [d_gr, d_gg]])
    np.fill_diagonal(full, np.inf)
    label = np.concatenate([np.ones(n_r, dtype=bool), np.zeros(n_g, dtype=bool)])
    return float(np.mean(label[full.argmin(axis=1)] == label))


def metrics_from_distances(d_gr: np.ndarray, d_gg: np.ndarray, d_rr: np.ndarray,
                           name: str) -> dict[str, float]:
    """``{'MMD-<name>', 'COV-<name>', '1-NNA-<name>'}`` from the three matrices of one distance."""
    mmd, cov = mmd_cov(d_gr)
    return {f"MMD-{name}": mmd, f"COV-{name}": cov, f"1-NNA-{name}": one_nna(d_rr, d_gr, d_gg)}


def _check_metrics(metrics: Iterable[str]) -> tuple[str, ...]:
    chosen = tuple(dict.fromkeys(m.strip().lower() for m in metrics if m.strip()))
    bad = [m for m in chosen if m not in METRICS]
    if bad or not chosen:
        raise ValueError(f"unknown metrics {bad or list(metrics)}; choose from {METRICS}")
    return chosen


def generation_metrics(gen_points: object, ref_points: object, metrics: Iterable[str] = ("cd",),
                       normalize: NormalizeMode | str = "bbox", *, workers: int = 1, backend: str = "auto",
                       device: str = "cpu", chunk: int = 8, progress: bool = False) -> dict[str, float]:
    """MMD/COV/1-NNA between generated and reference stacks of point clouds ((M, N, 3) each).

    Each cloud is normalised on its own (``normalize``: bbox, sphere or none) before any distance.
    Keys are PointFlow's names: ``MMD-CD``, ``COV-CD``, ``1-NNA-CD`` (and ``-EMD``); MMD in raw units
    (squared for CD), COV and 1-NNA as fractions. Cost: |G|·|R| + |G|(|G|-1)/2 + |R|(|R|-1)/2 pairs.
    """
    chosen = _check_metrics(metrics)
    gen = normalize_points(_stack(gen_points), normalize)
    ref = normalize_points(_stack(ref_points), normalize)
    out: dict[str, float] = {}
    for metric in chosen:
        if metric == "cd":
            def dist(a: np.ndarray, b: np.ndarray | None) -> np.ndarray:
                return pairwise_chamfer(a, b, chunk, backend=backend, device=device, workers=workers,
                                        progress=progress)
        else:
            def dist(a: np.ndarray, b: np.ndarray | None) -> np.ndarray:
                return pairwise_emd(a, b, workers, progress=progress)
        d_gr = dist(gen, ref)
        out.update(metrics_from_distances(d_gr, dist(gen, None), dist(ref, None), metric.upper()))
    return out


def inversion_metrics(inputs: object, outputs: object, metrics: Iterable[str] = ("cd", "emd"),
                      normalize: NormalizeMode | str = "bbox", *, workers: int = 1,
                      progress: bool = False) -> dict[str, np.ndarray]:
    """Per-pair CD/EMD between inputs[k] and outputs[k] (each normalised on its own); keys 'CD', 'EMD'."""
    from wavediff.models.evaluation.distances import paired_distances

    chosen = _check_metrics(metrics)
    a = normalize_points(_stack(inputs), normalize)
    b = normalize_points(_stack(outputs), normalize)
    return {m.upper(): paired_distances(a, b, m, workers=workers, progress=progress) for m in chosen}


def _stack(points: object) -> np.ndarray:
    if hasattr(points, "detach"):
        points = points.detach().cpu().numpy()  # type: ignore[union-attr]
    if isinstance(points, np.ndarray):
        return points
    clouds = [np.asarray(p) for p in points]  # type: ignore[union-attr]
    sizes = {c.shape for c in clouds}
    if len(sizes) != 1:
        raise ValueError(f"point clouds must all have the same shape to be stacked, found {sorted(sizes)}")
    return np.stack(clouds)
