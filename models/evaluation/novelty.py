"""Novelty analysis (paper §5.5): is each generated shape new, or a copy of a training shape?

For every generated shape we retrieve its nearest training shape by CD (and, on request, by LFD, the
paper's choice); the histogram of those distances shows how far generation strays from the training set,
and renders of the pairs at the 10th/50th/90th percentile show what a given distance looks like.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wavediff.models.evaluation.distances import pairwise_chamfer
from wavediff.models.evaluation.io import ShapeSet
from wavediff.models.evaluation.sampling import NormalizeMode, normalize_points

PERCENTILES = (10, 50, 90)
SCALE = {"CD": 1e3, "LFD": 1.0}  # tables and plots show CD × 10³ and LFD as the tool gives it; JSON keeps raw
LABEL = {"CD": "CD x 10^3 (squared distances, sum of both directions)", "LFD": "LFD (Chen et al. 2003)"}


@dataclass
class Novelty:
    nearest: np.ndarray  # (G,) index of the nearest training shape
    distance: np.ndarray  # (G,) its distance (raw units)
    picks: dict[int, int]  # percentile → index of the generated shape shown for it


def percentile_picks(distances: np.ndarray, percentiles: Sequence[int] = PERCENTILES) -> dict[int, int]:
    """For each percentile p, the generated shape whose distance is closest to ``np.percentile(d, p)``
    (linear interpolation; ties to the lowest index)."""
    d = np.asarray(distances, dtype=np.float64)
    return {int(p): int(np.argmin(np.abs(d - np.percentile(d, p)))) for p in percentiles}


def nearest_of(d: np.ndarray) -> Novelty:
    """Nearest training shape per generated shape from a (G, T) distance matrix (ties to the lowest index)."""
    nearest = d.argmin(axis=1)
    distance = d[np.arange(len(d)), nearest]
    return Novelty(nearest=nearest, distance=distance, picks=percentile_picks(distance))


def nearest_training(gen_points: np.ndarray, train_points: np.ndarray,
                     normalize: NormalizeMode | str = "bbox", *, workers: int = 1, backend: str = "auto",
                     device: str = "cpu", progress: bool = False) -> Novelty:
    """Nearest training shape by CD for each generated shape (both normalised per shape first)."""
    gen = normalize_points(gen_points, normalize)
    train = normalize_points(train_points, normalize)
    return nearest_of(pairwise_chamfer(gen, train, backend=backend, device=device, workers=workers,
                                       progress=progress))


def _displayable(shapes: ShapeSet, k: int) -> object:
    """A mesh (normalised into the render frame) when the shape came from one, else its points."""
    if shapes.sampled[k]:
        from wavediff.models.representation.mesh_io import load_mesh, normalize_mesh

        return normalize_mesh(load_mesh(shapes.paths[k]))
    return normalize_points(shapes.points[k], "bbox") * 0.9


def _summary(result: Novelty) -> dict[str, float]:
    return {"mean": float(result.distance.mean()), "median": float(np.median(result.distance)),
            **{f"p{p}": float(np.percentile(result.distance, p)) for p in result.picks}}


def _pictures(out: Path, suffix: str, metric: str, gen: ShapeSet, train: ShapeSet, result: Novelty,
              tile: int) -> dict[str, str]:
    from wavediff.models.evaluation.plots import histogram_image
    from wavediff.models.evaluation.render import render_grid, save_png

    scaled = result.distance * SCALE[metric]
    marks = {f"p{p}": float(np.percentile(scaled, p)) for p in result.picks}
    hist = histogram_image(scaled, title=f"{metric} to the nearest training shape ({len(gen)} generated)",
                           xlabel=LABEL[metric], marks=marks)
    files = {"histogram": f"histogram{suffix}.png", "pairs": f"percentile_pairs{suffix}.png"}
    save_png(hist, out / files["histogram"])
    items: list[object] = []
    labels: list[str] = []
    for p, g in result.picks.items():
        t = int(result.nearest[g])
        items += [_displayable(gen, g), _displayable(train, t)]
        labels += [f"p{p} generated: {gen.names[g]}", f"train: {train.names[t]}, {metric} {scaled[g]:.4g}"
                   + ("e-3" if metric == "CD" else "")]
    save_png(render_grid(items, cols=2, size=tile, labels=labels), out / files["pairs"])
    return files


def write_report(out_dir: str | Path, gen: ShapeSet, train: ShapeSet, results: dict[str, Novelty],
                 settings: dict[str, object], *, tile: int = 224) -> dict[str, object]:
    """``novelty.json`` plus a histogram and percentile renders per metric (``results``: metric → Novelty).

    The first metric fills the top-level keys and ``histogram.png`` / ``percentile_pairs.png``; every other
    one gets its own block in the JSON (``"LFD": {...}``) and ``histogram_lfd.png`` / ``percentile_pairs_lfd.png``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, object] = {"settings": settings}
    for k, (metric, result) in enumerate(results.items()):
        block: dict[str, object] = {
            "metric": metric,
            "summary": {"n_generated": len(gen), "n_train": len(train), **_summary(result)},
            "percentile_pairs": {
                f"p{p}": {"generated": gen.names[g], "train": train.names[int(result.nearest[g])],
                          metric: float(result.distance[g])} for p, g in result.picks.items()},
            "shapes": [{"generated": gen.names[i], "nearest_train": train.names[int(result.nearest[i])],
                        metric: float(result.distance[i])} for i in range(len(gen))],
            "files": _pictures(out, "" if k == 0 else f"_{metric.lower()}", metric, gen, train, result, tile),
        }
        if k == 0:
            report.update(block)
        else:
            report[metric] = block
    (out / "novelty.json").write_text(json.dumps(report, indent=2))
    return report
