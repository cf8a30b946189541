"""Evaluation suite: surface sampling, CD/EMD, PointFlow generation metrics, inversion and novelty.

Every convention (units, normalisation, tie handling, point counts, EMD exactness) is stated in
docs/evaluation.md and in the docstrings of the module that implements it. Names are imported lazily
(PEP 562), so ``import models.evaluation`` is cheap and EMD worker processes load only what they use;
torch is imported only by the optional torch CD backend.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "chamfer_distance": "distances", "emd": "distances", "paired_distances": "distances",
    "pairwise_chamfer": "distances", "pairwise_emd": "distances",
    "Components": "connectivity", "components": "connectivity", "one_piece_fractions": "connectivity",
    "ShapeSet": "io", "load_shape_folder": "io",
    "generation_metrics": "metrics", "inversion_metrics": "metrics", "metrics_from_distances": "metrics",
    "mmd_cov": "metrics", "one_nna": "metrics",
    "Novelty": "novelty", "nearest_training": "novelty", "percentile_picks": "novelty",
    "DEFAULT_POINTS": "sampling", "NORMALIZE_MODES": "sampling", "normalize_points": "sampling",
    "sample_surface": "sampling",
}

if TYPE_CHECKING:
    from wavediff.models.evaluation.connectivity import Components, components, one_piece_fractions
    from wavediff.models.evaluation.distances import (
        chamfer_distance,
        emd,
        paired_distances,
        pairwise_chamfer,
        pairwise_emd,
    )
    from wavediff.models.evaluation.io import ShapeSet, load_shape_folder
    from wavediff.models.evaluation.metrics import (
        generation_metrics,
        inversion_metrics,
        metrics_from_distances,
        mmd_cov,
        one_nna,
    )
    from wavediff.models.evaluation.novelty import Novelty, nearest_training, percentile_picks
    from wavediff.models.evaluation.sampling import DEFAULT_POINTS, NORMALIZE_MODES, normalize_points, sample_surface

__all__ = [
    "Components",
    "DEFAULT_POINTS",
    "NORMALIZE_MODES",
    "Novelty",
    "ShapeSet",
    "chamfer_distance",
    "components",
    "emd",
    "generation_metrics",
    "inversion_metrics",
    "load_shape_folder",
    "metrics_from_distances",
    "mmd_cov",
    "nearest_training",
    "normalize_points",
    "one_nna",
    "one_piece_fractions",
    "paired_distances",
    "pairwise_chamfer",
    "pairwise_emd",
    "percentile_picks",
    "sample_surface",
]


def __getattr__(name: str) -> object:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
