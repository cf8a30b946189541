"""Novelty analysis (paper §5.5): is each generated shape new, or a copy of a training shape?

For every generated shape we retrieve its nearest training shape by CD; the histogram of those
distances shows how far generation strays from the training set, and renders of the pairs at the
10th/50th/90th percentile show what a given distance looks like.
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
CD_SCALE = 1e3  # tables and plots show CD × 10³, JSON keeps raw units


@dataclass
class Novelty:
    nearest: np.ndarray  # (G,) index of the nearest training shape
    distance: np.ndarray  # (G,) its CD (raw units)
    picks: dict[int, int]  # percentile → index of the generated shape shown for it


def percentile_picks(distances: np.ndarray, percentiles: Sequence[int] = PERCENTILES) -> dict[int, int]:
    """For each percentile p, the generated shape whose distance is closest to ``np.percentile(d, p)``
    (linear interpolation; ties to the lowest index)."""
    d = np.asarray(distances, dtype=np.float64)
    return {int(p): int(np.argmin(np.abs(d - np.percentile(d, p)))) for p in percentiles}


def nearest_training(gen_points: np.ndarray, train_points: np.ndarray,
                     normalize: NormalizeMode | str = "bbox", *, workers: int = 1, backend: str = "auto",
                     device: str = "cpu", progress: bool = False) -> Novelty:
    """Nearest training shape by CD for each generated shape (both normalised per shape first)."""
    gen = normalize_points(gen_points, normalize)
    train = normalize_points(train_points, normalize)
    d = pairwise_chamfer(gen, train, backend=backend, device=device, workers=workers, progress=progress)
    nearest = d.argmin(axis=1)
    distance = d[np.arange(len(gen)), nearest]
    return Novelty(nearest=nearest, distance=distance, picks=percentile_picks(distance))


def _displayable(shapes: ShapeSet, k: int) -> object:
    """A mesh (normalised into the render frame) when the shape came from one, else its points."""
    if shapes.sampled[k]:
        from wavediff.models.representation.mesh_io import load_mesh, normalize_mesh

        return normalize_mesh(load_mesh(shapes.paths[k]))
    return normalize_points(shapes.points[k], "bbox") * 0.9


def write_report(out_dir: str | Path, gen: ShapeSet, train: ShapeSet, result: Novelty,
                 settings: dict[str, object], *, tile: int = 224) -> dict[str, object]:
    """Write ``novelty.json``, ``histogram.png`` and ``percentile_pairs.png`` into ``out_dir``."""
    from wavediff.models.evaluation.plots import histogram_image
    from wavediff.models.evaluation.render import render_grid, save_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scaled = result.distance * CD_SCALE
    marks = {f"p{p}": float(np.percentile(scaled, p)) for p in result.picks}
    hist = histogram_image(scaled, title=f"CD to the nearest training shape ({len(gen)} generated)",
                           xlabel="CD x 10^3 (squared distances, sum of both directions)", marks=marks)
    save_png(hist, out / "histogram.png")
    items: list[object] = []
    labels: list[str] = []
    for p, g in result.picks.items():
        t = int(result.nearest[g])
        items += [_displayable(gen, g), _displayable(train, t)]
        labels += [f"p{p} generated: {gen.names[g]}", f"train: {train.names[t]}, CD {scaled[g]:.3g}e-3"]
    save_png(render_grid(items, cols=2, size=tile, labels=labels), out / "percentile_pairs.png")
    report: dict[str, object] = {
        "settings": settings,
        "summary": {
            "n_generated": len(gen), "n_train": len(train),
            "mean": float(result.distance.mean()), "median": float(np.median(result.distance)),
            **{f"p{p}": float(np.percentile(result.distance, p)) for p in result.picks},
        },
        "percentile_pairs": {
            f"p{p}": {"generated": gen.names[g], "train": train.names[int(result.nearest[g])],
                      "CD": float(result.distance[g])} for p, g in result.picks.items()},
        "shapes": [{"generated": gen.names[k], "nearest_train": train.names[int(result.nearest[k])],
                    "CD": float(result.distance[k])} for k in range(len(gen))],
        "files": {"histogram": "histogram.png", "pairs": "percentile_pairs.png"},
    }
    (out / "novelty.json").write_text(json.dumps(report, indent=2))
    return report
