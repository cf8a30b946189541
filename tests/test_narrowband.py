"""The numba narrow band and crossing-edge sign propagation against per-voxel libigl queries."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.narrowband import band_unsigned, component_samples
from wavediff.models.representation.tsdf import SHELL, compute_tsdf, grid_points, unsigned_distance, winding_number


def reference_tsdf(mesh: trimesh.Trimesh, n: int, clip: float = 0.1) -> np.ndarray:
    """Every voxel queried: exact distance and a per-voxel winding-number sign."""
    pts = grid_points(n)
    d = np.minimum(unsigned_distance(pts, mesh), clip)
    return np.where(winding_number(pts, mesh) > 0.5, -d, d).reshape(n, n, n)


@pytest.mark.parametrize("n", [8, 37, 48])
def test_band_matches_igl_at_any_size(furniture_dir, n: int) -> None:
    mesh = load_normalized(furniture_dir / "kaykit_armchair.glb")
    dist, cross = band_unsigned(mesh.vertices, mesh.faces, n, 0.1)
    ref = np.minimum(unsigned_distance(grid_points(n), mesh), 0.1).reshape(n, n, n)
    np.testing.assert_allclose(dist, ref, atol=1e-6)
    h = 2 / (n - 1)
    assert not cross[dist > 0.5 * h].any()  # masks only on the shell


@pytest.mark.parametrize("name", ["kaykit_armchair.glb", "kenney_chair.glb", "kenney_table.glb"])
def test_tsdf_equals_per_voxel_reference(furniture_dir, name: str) -> None:
    mesh = load_normalized(furniture_dir / name)
    np.testing.assert_allclose(compute_tsdf(mesh, 41), reference_tsdf(mesh, 41), atol=1e-6)


def test_plate_thinner_than_a_voxel() -> None:
    """Crossings stop the sign from leaking through a plate that no voxel centre lies inside; the plate, which
    the winding number's inside cannot show on the grid, becomes a solid ``SHELL`` voxels thick on each side (the
    union with its unsigned distance less t), and the box keeps its own field."""
    n = 33
    h = 2 / (n - 1)
    plate = trimesh.creation.box(extents=(1.6, 1.6, 0.3 * h))
    plate.apply_translation([0, 0, 0.5 * h])  # between two grid planes
    box = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    box.apply_translation([0, 0, -0.5])
    mesh = trimesh.util.concatenate([plate, box])
    sdf = compute_tsdf(mesh, n)
    t = SHELL * h
    sheet = np.minimum(unsigned_distance(grid_points(n), plate), 0.1 + t).reshape(n, n, n) - t
    np.testing.assert_allclose(sdf, np.minimum(reference_tsdf(mesh, n), sheet), atol=1e-6)
    assert (sdf < 0).sum() > (reference_tsdf(mesh, n) < 0).sum()


def test_surface_through_voxel_centres() -> None:
    """Faces lying exactly on grid planes (d = 0 at voxel centres) agree wherever the sign is defined."""
    n = 33
    mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # faces at ±0.5 = grid planes for n = 33
    sdf = compute_tsdf(mesh, n)
    ref = reference_tsdf(mesh, n)
    defined = np.abs(ref) > 1e-9
    np.testing.assert_array_equal(sdf[defined] < 0, ref[defined] < 0)
    assert (sdf < 0).sum() == (np.abs(grid_points(n)).max(1) < 0.5).sum()


def test_component_samples_are_spread_and_deterministic() -> None:
    labels = np.repeat(np.array([0, 1, 2, 1, 3], dtype=np.int32), [5, 10, 3, 10, 1])
    counts = np.bincount(labels)
    picks, owners = component_samples(labels, counts, 4)
    assert (labels[picks] == owners).all()
    assert np.bincount(owners, minlength=4).tolist() == [0, 4, 3, 1]
    assert len(set(picks.tolist())) == len(picks)
    again, _ = component_samples(labels, counts, 4)
    np.testing.assert_array_equal(picks, again)


def test_zero_area_triangles_are_measured_as_edges() -> None:
    """Real files carry degenerate faces (repeated or collinear vertices): no error, same field."""
    box = trimesh.creation.box(extents=(1.0, 0.8, 0.6))
    v = np.vstack([box.vertices, [[0.0, 0.0, 0.7], [0.2, 0.0, 0.7], [0.4, 0.0, 0.7]]])
    f = np.vstack([box.faces, [[8, 8, 9], [8, 9, 10], [8, 8, 8]]])  # repeated, collinear, a point
    mesh = trimesh.Trimesh(v, f, process=False)
    np.testing.assert_allclose(compute_tsdf(mesh, 29), reference_tsdf(mesh, 29), atol=1e-6)
