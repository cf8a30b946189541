"""Procedural families: deterministic, varied, with part layouts; their TSDF is exact."""

from __future__ import annotations

import numpy as np
import pytest

from wavediff.models.data.shapes import FAMILIES, make_shape
from wavediff.models.data.shapes.primitives import (
    Box,
    CappedCone,
    Cylinder,
    Difference,
    RoundCone,
    Slab,
    Sphere,
    Turned,
    box_from_bounds,
)
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf


@pytest.mark.parametrize(("family", "key", "n_kinds"), [
    ("chair", "base", 3), ("armchair", "base", 2), ("table", "base", 3),
    ("airplane", "kind", 3), ("airplane", "tail", 3), ("airplane", "engines", 5),
    ("cabinet", "shape", 5), ("cabinet", "front", 4), ("cabinet", "base", 4),
    ("lamp", "kind", 3), ("lamp", "shade", 3), ("lamp", "stem", 3), ("lamp", "base", 4),
])
def test_deterministic_and_varied(family: str, key: str, n_kinds: int) -> None:
    a, b = make_shape(family, 5), make_shape(family, 5)
    np.testing.assert_array_equal(a.tsdf(24), b.tsdf(24))
    kinds = {tuple(sorted(make_shape(family, s).attributes.items())) for s in range(60)}
    assert len(kinds) >= 6
    values = {make_shape(family, s).attributes[key] for s in range(60)}
    assert len(values) >= n_kinds


@pytest.mark.parametrize("family", FAMILIES)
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


POINTS = np.random.default_rng(0).uniform(-1.0, 1.0, (4000, 3))
GRID = np.stack(np.meshgrid(*[np.linspace(-1.0, 1.0, 81)] * 3, indexing="ij"), -1).reshape(-1, 3)


def test_new_primitives_reduce_to_known_exact_ones() -> None:
    """Equal radii, a rectangle and a quarter turn give the capsule, cylinder and box, whose SDFs are known."""
    a, b, r = np.array([0.0, -0.3, 0.0]), np.array([0.2, 0.4, 0.1]), 0.15
    t = np.clip((POINTS - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    capsule = np.linalg.norm(POINTS - (a + t[:, None] * (b - a)), axis=1) - r
    np.testing.assert_allclose(RoundCone(tuple(a), tuple(b), r, r).sdf(POINTS), capsule, atol=1e-12)
    cylinder = Cylinder((0.1, 0.0, 0.0), 0.3, 0.4, axis=1).sdf(POINTS)
    frustum = CappedCone((0.1, -0.4, 0.0), (0.1, 0.4, 0.0), 0.3, 0.3)
    np.testing.assert_allclose(frustum.sdf(POINTS), cylinder, atol=1e-12)
    box = box_from_bounds((-0.3, -0.1, -0.2), (0.4, 0.1, 0.5)).sdf(POINTS)
    square = ((-0.3, -0.2), (0.4, -0.2), (0.4, 0.5), (-0.3, 0.5))
    np.testing.assert_allclose(Slab(square, 0.1, axis=1).sdf(POINTS), box, atol=1e-12)
    upright = box_from_bounds((-0.1, -0.3, -0.2), (0.1, 0.4, 0.5)).sdf(POINTS)
    turned = Turned(box_from_bounds((-0.3, -0.1, -0.2), (0.4, 0.1, 0.5)), 2, np.pi / 2)
    np.testing.assert_allclose(turned.sdf(POINTS), upright, atol=1e-12)


@pytest.mark.parametrize("prim", [
    RoundCone((0.0, 0.0, 0.0), (0.0, 0.6, 0.2), 0.2, 0.05),
    CappedCone((0.0, 0.0, 0.0), (0.1, 0.6, 0.2), 0.3, 0.1),
    Slab(((0.0, -0.2), (0.6, -0.5), (0.6, -0.35), (0.0, 0.2)), 0.03, axis=1, level=0.1),
], ids=["round_cone", "capped_cone", "swept_slab"])
def test_new_primitives_are_distance_fields(prim) -> None:
    """|∇d| = 1 away from the medial axis: a field with another slope would bend the TSDF's narrow band."""
    h = 1e-5
    grad = np.stack([(prim.sdf(POINTS + h * e) - prim.sdf(POINTS - h * e)) / (2 * h) for e in np.eye(3)], axis=1)
    assert np.median(np.abs(np.linalg.norm(grad, axis=1) - 1.0)) < 1e-6


@pytest.mark.parametrize("prim", [
    CappedCone((0.0, 0.0, 0.0), (0.1, 0.6, 0.2), 0.3, 0.1),
    Turned(Slab(((0.0, -0.2), (0.6, -0.5), (0.6, -0.35), (0.0, 0.2)), 0.04, axis=1), 2, 0.3),
    Difference(Difference(Sphere((0.0, 0.0, 0.0), 0.5), Sphere((0.0, 0.0, 0.0), 0.4)),
               Box((0.0, -0.5, 0.0), (0.5, 0.5, 0.5))),
], ids=["capped_cone", "turned_slab", "dome"])
def test_bounds_are_tight(prim) -> None:
    """Bounds hold every inside point and are no more than a grid step loose: the normalisation of a
    shape (longest side 1.8) is taken from them."""
    inside = GRID[prim.sdf(GRID) <= 0]
    lo, hi = prim.bounds()
    step = 2.0 / 80
    assert (inside >= lo - 1e-9).all() and (inside <= hi + 1e-9).all()
    assert (inside.min(axis=0) - lo < step * 1.01).all() and (hi - inside.max(axis=0) < step * 1.01).all()


@pytest.mark.parametrize(("family", "names"), [
    ("airplane", {"fuselage", "wings", "tail", "engines"}),
    ("cabinet", {"body"}),
    ("lamp", {"base", "stem", "shade"}),
])
def test_new_families_layouts_fill_the_frame(family: str, names: set[str]) -> None:
    for s in range(20):
        parts = make_shape(family, s).part_boxes()
        assert names <= set(parts)
        lo = np.array([v[0] for v in parts.values()])
        hi = np.array([v[1] for v in parts.values()])
        assert np.isclose((hi.max(0) - lo.min(0)).max(), 1.8)


def test_lamp_thickness_uses_an_upper_bound_of_its_longest_side() -> None:
    """Stems are sized from ``height`` (×1.4 for desk lamps): a lamp longer than that would get stems
    thinner than STEM_VOXELS after normalisation."""
    for s in range(600):
        shape = make_shape("lamp", s)
        lo, hi = shape.raw_bounds()
        bound = (hi[1] - lo[1]) * (1.4 if shape.attributes["kind"] == "desk" else 1.0)
        assert (hi - lo).max() <= bound + 1e-9


@pytest.mark.parametrize("family", ["airplane", "cabinet", "lamp"])
def test_thin_parts_survive_the_models_representation(family: str) -> None:
    """Wings, fins, stems and shade walls stay one piece in the 64³ J=2 pyramid with the finest level
    dropped (what a ``cpu`` model stores); ``scripts/family_gallery.py --count 200`` measures more seeds."""
    import torch

    from wavediff.models.evaluation.connectivity import components
    from wavediff.models.representation.wavelet import decompose

    whole = 0
    for s in range(6):
        volume = torch.from_numpy(make_shape(family, s).tsdf(64))[None, None].double()
        mesh = volume_to_mesh(decompose(volume, 2).compact().squeeze().numpy())
        whole += components(mesh).count == 1
    assert whole >= 5


def test_closed_cabinets_hold_no_sealed_cavity_and_keep_their_bar_handles() -> None:
    """A carcass closed by doors or drawers is solid behind them and bar handles are BAR_VOXELS thick: a
    hollow one came out of the 64³ pyramid as two surfaces (the cavity sealed once the reveals closed), and
    1.2-voxel bars as loose pieces."""
    import torch

    from wavediff.models.evaluation.connectivity import components
    from wavediff.models.representation.wavelet import decompose

    seeds = [s for s in range(60) if make_shape("cabinet", s).attributes["front"] == "doors"
             and make_shape("cabinet", s).attributes["handles"] == "bar"][:4]
    assert len(seeds) == 4
    for s in seeds:
        volume = torch.from_numpy(make_shape("cabinet", s).tsdf(64))[None, None].double()
        mesh = volume_to_mesh(decompose(volume, 2).compact().squeeze().numpy())
        assert components(mesh).count == 1, s
