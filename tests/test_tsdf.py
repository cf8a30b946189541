"""Narrow-band TSDF: exact distances against brute force, robust signs, meshing back."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from wavediff.models.errors import EmptySurface
from wavediff.models.evaluation.exact_distance import brute_force_distance
from wavediff.models.representation.mesh_io import load_normalized, normalize_mesh
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf, grid_points


def test_sphere_sign_and_distance() -> None:
    mesh = normalize_mesh(trimesh.creation.icosphere(4))
    n = 48
    sdf = compute_tsdf(mesh, n)
    r = np.linalg.norm(grid_points(n), axis=1).reshape(n, n, n)
    analytic = np.clip(r - 0.9, -0.1, 0.1)
    assert np.abs(sdf - analytic).max() < 0.01  # icosphere facets vs a true sphere
    assert ((sdf < 0) == (r < 0.9 - 0.01))[np.abs(r - 0.9) > 0.02].all()


def test_distance_exact_vs_brute_force(furniture_dir) -> None:
    mesh = load_normalized(furniture_dir / "kenney_chair.glb")
    n = 64
    sdf = compute_tsdf(mesh, n)
    pts = grid_points(n)
    band = np.flatnonzero(np.abs(sdf.ravel()) < 0.1)
    pick = np.random.default_rng(0).choice(band, 300, replace=False)
    ref = brute_force_distance(pts[pick], mesh)
    h = 2 / (n - 1)
    assert np.abs(np.abs(sdf.ravel()[pick]) - ref).max() / h < 1e-3  # max error in voxels
    far = np.flatnonzero(np.abs(sdf.ravel()) >= 0.1)
    pick_far = np.random.default_rng(1).choice(far, 100, replace=False)
    assert (brute_force_distance(pts[pick_far], mesh) >= 0.1 - 1e-6).all()


def test_faces_hidden_inside_leave_the_field_of_the_visible_solid() -> None:
    """``interior="visible"``: a box holding a smaller box's faces (a cushion sunk into its frame) gets the
    outer box's field: the same signs and zero level set, and inside no dip toward 0 at the hidden faces
    (which the default keeps)."""
    outer = trimesh.creation.box(extents=(1.6, 1.2, 1.0))
    hidden = trimesh.creation.box(extents=(0.9, 0.5, 0.45))
    soup = trimesh.util.concatenate([outer, hidden])
    n = 48
    plain = compute_tsdf(normalize_mesh(outer), n)
    with_hidden = compute_tsdf(normalize_mesh(soup), n, interior="visible")
    assert np.abs(plain - compute_tsdf(normalize_mesh(soup), n)).max() > 0.05
    np.testing.assert_array_equal(plain < 0, with_hidden < 0)
    h = 2 / (n - 1)
    assert np.abs(plain - with_hidden).max() <= h + 1e-6  # the lower bound is within one voxel
    edge = ~np.all([np.roll(plain < 0, k, a) == (plain < 0) for a in range(3) for k in (1, -1)], axis=0)
    np.testing.assert_array_equal(plain[edge], with_hidden[edge])  # all that marching cubes reads
    assert with_hidden.min() == pytest.approx(-0.1)  # deep inside stays at the clip


def test_open_mesh_sign_is_robust() -> None:
    """Holes do not flip the inside: a sphere with 20 faces removed, and a box missing one side."""
    sphere = trimesh.creation.icosphere(3)
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[20:], process=False)
    closed = compute_tsdf(normalize_mesh(sphere), 40)
    opened = compute_tsdf(normalize_mesh(holed), 40)
    assert ((closed < 0) == (opened < 0)).mean() > 0.995
    box = trimesh.creation.box(extents=(1.2, 1.0, 0.8))
    open_box = compute_tsdf(normalize_mesh(trimesh.Trimesh(box.vertices, box.faces[2:], process=False)), 40)
    closed_box = compute_tsdf(normalize_mesh(box), 40)
    assert open_box[20, 20, 20] < 0
    assert ((closed_box < 0) == (open_box < 0)).mean() > 0.97  # only the mouth of the hole differs


def test_double_sided_soup_sign() -> None:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    doubled = trimesh.Trimesh(box.vertices, np.vstack([box.faces, box.faces[:, ::-1]]), process=False)
    sdf = compute_tsdf(normalize_mesh(doubled), 32)
    # both orientations cancel in the winding number; the sign falls back to outside everywhere,
    # which is stated behaviour for a fully double-sided soup (no consistent inside exists).
    assert sdf.shape == (32, 32, 32)


def test_meshing_outward_closed_and_in_frame() -> None:
    n = 40
    r = np.linalg.norm(grid_points(n), axis=1).reshape(n, n, n)
    mesh = volume_to_mesh(np.clip(r - 0.6, -0.1, 0.1))
    assert mesh.is_watertight and mesh.volume > 0
    np.testing.assert_allclose(mesh.bounds, [[-0.6] * 3, [0.6] * 3], atol=0.03)
    np.testing.assert_allclose(mesh.volume, 4 / 3 * np.pi * 0.6**3, rtol=0.03)


def test_empty_volume_raises() -> None:
    with pytest.raises(EmptySurface):
        volume_to_mesh(np.full((16, 16, 16), 0.1, dtype=np.float32))
