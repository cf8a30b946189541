"""Procedural families: deterministic, varied, with part layouts; their TSDF is exact."""

from __future__ import annotations

import numpy as np
import pytest

from wavediff.models.data.shapes import make_shape
from wavediff.models.data.shapes.primitives import Box
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf


@pytest.mark.parametrize(("family", "n_bases"), [("chair", 3), ("armchair", 2), ("table", 3)])
def test_deterministic_and_varied(family: str, n_bases: int) -> None:
    a, b = make_shape(family, 5), make_shape(family, 5)
    np.testing.assert_array_equal(a.tsdf(24), b.tsdf(24))
    kinds = {tuple(sorted(make_shape(family, s).attributes.items())) for s in range(40)}
    assert len(kinds) >= 6
    bases = {make_shape(family, s).attributes["base"] for s in range(40)}
    assert len(bases) >= n_bases


@pytest.mark.parametrize("family", ["chair", "armchair", "table"])
def test_every_seed_builds(family: str) -> None:
    """A seed whose draws fall outside a range would be skipped by ``prepare``; none may."""
    for s in [*range(1200), *range(100_000, 100_200)]:
        make_shape(family, s)


def test_rounded_box_is_exact_along_axes_and_at_corners() -> None:
    box = Box((0.0, 0.0, 0.0), (0.5, 0.3, 0.2), radius=0.1)
    pts = np.array([[0.7, 0.0, 0.0], [0.0, -0.4, 0.0], [0.0, 0.0, 0.2], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(box.sdf(pts), [0.2, 0.1, 0.0, -0.2], atol=1e-12)
    corner = np.array([[0.4, 0.2, 0.1]]) + 0.3 / np.sqrt(3)  # along the diagonal from the rounding's centre
    np.testing.assert_allclose(box.sdf(corner), [0.2], atol=1e-12)


def test_tilted_box_leans_back_and_its_bounds_hold_it() -> None:
    box = Box((0.0, 0.0, 0.0), (0.3, 0.5, 0.05), radius=0.02, tilt=0.3)
    top = np.array([[0.0, 0.5 * np.cos(0.3), -0.5 * np.sin(0.3)]])  # the lean takes the top toward −z
    assert abs(box.sdf(top)[0]) < 1e-9
    g = np.stack(np.meshgrid(*[np.linspace(-0.7, 0.7, 41)] * 3, indexing="ij"), -1).reshape(-1, 3)
    inside = g[box.sdf(g) <= 0]
    lo, hi = box.bounds()
    assert len(inside) and (inside >= lo - 1e-9).all() and (inside <= hi + 1e-9).all()


def test_armchair_has_cushions_inside_its_arms() -> None:
    for s in range(10):
        shape = make_shape("armchair", s)
        parts = shape.part_boxes()
        assert {"seat", "back"} <= set(parts)
        lo = np.array([v[0] for v in parts.values()])
        hi = np.array([v[1] for v in parts.values()])
        assert np.isclose((hi.max(0) - lo.min(0)).max(), 1.8)
        if shape.attributes["arms"]:
            arms, seat = parts["arms"], parts["seat"]
            assert arms[0][0] < seat[0][0] and seat[1][0] < arms[1][0]  # the seat sits between the arms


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
