"""Procedural families: deterministic, varied, with part layouts; their TSDF is exact."""

from __future__ import annotations

import numpy as np
import pytest

from wavediff.models.data.shapes import make_shape
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf


@pytest.mark.parametrize("family", ["chair", "table"])
def test_deterministic_and_varied(family: str) -> None:
    a, b = make_shape(family, 5), make_shape(family, 5)
    np.testing.assert_array_equal(a.tsdf(24), b.tsdf(24))
    kinds = {tuple(sorted(make_shape(family, s).attributes.items())) for s in range(40)}
    assert len(kinds) >= 6
    bases = {make_shape(family, s).attributes["base"] for s in range(40)}
    assert len(bases) >= 3


def test_chair_part_layout_in_frame() -> None:
    for s in range(10):
        shape = make_shape("chair", s)
        parts = shape.part_boxes()
        assert {"seat", "back", "legs"} <= set(parts)
        lo = np.array([v[0] for v in parts.values()])
        hi = np.array([v[1] for v in parts.values()])
        assert lo.min() >= -0.9 - 1e-6 and hi.max() <= 0.9 + 1e-6
        assert np.isclose((hi.max(0) - lo.min(0)).max(), 1.8)
        assert parts["legs"][1][1] <= parts["seat"][1][1]  # legs below the seat top (y up)


def test_analytic_tsdf_matches_mesh_tsdf() -> None:
    shape = make_shape("chair", 2)
    analytic = shape.tsdf(48)
    mesh = volume_to_mesh(shape.tsdf(96))
    from_mesh = compute_tsdf(mesh, 48)
    h = 2 / 47
    assert ((analytic < 0) == (from_mesh < 0)).mean() > 0.99
    assert np.median(np.abs(analytic - from_mesh)) < 0.2 * h
