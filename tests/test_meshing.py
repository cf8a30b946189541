"""Meshing: the zero level set, and joining a surface that falls into pieces (join_gaps)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.inference.inversion import closer_surface
from wavediff.models.representation.meshing import JOIN_STEP, piece_count, volume_to_mesh
from wavediff.models.representation.upload import SURFACE_POINTS

N = 48
GRID = np.stack(np.meshgrid(*[np.linspace(-1, 1, N)] * 3, indexing="ij"))


def box_sdf(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> np.ndarray:
    """Exact SDF of an axis-aligned box on the grid (negative inside)."""
    lo_, hi_ = np.asarray(lo)[:, None, None, None], np.asarray(hi)[:, None, None, None]
    centre, half = (lo_ + hi_) / 2, (hi_ - lo_) / 2
    q = np.abs(GRID - centre) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=0)
    inside = np.minimum(q.max(axis=0), 0.0)
    return outside + inside


def two_boxes(gap: float) -> np.ndarray:
    """A seat and a leg below it, ``gap`` apart, clipped like the service's TSDF."""
    seat = box_sdf((-0.6, -0.6, 0.0), (0.6, 0.6, 0.2))
    leg = box_sdf((-0.1, -0.1, -0.8), (0.1, 0.1, -gap))
    return np.clip(np.minimum(seat, leg), -0.1, 0.1).astype(np.float32)


def test_a_narrow_gap_is_joined_and_a_wide_one_is_not() -> None:
    narrow = two_boxes(0.06)  # the voxel in the gap holds 0.021: levels from 0.03 reach across it
    assert piece_count(volume_to_mesh(narrow)) == 2  # the zero level set: the leg floats
    joined = volume_to_mesh(narrow, join_gaps=0.04)
    assert piece_count(joined) == 1 and joined.metadata["iso_level"] == pytest.approx(0.03)
    assert piece_count(volume_to_mesh(narrow, join_gaps=2 * JOIN_STEP)) == 2  # too small an offset
    wide = two_boxes(0.4)
    plain = volume_to_mesh(wide)
    kept = volume_to_mesh(wide, join_gaps=0.04)
    assert piece_count(kept) == 2 and kept.metadata["iso_level"] == 0.0
    np.testing.assert_array_equal(kept.vertices, plain.vertices)  # nothing joins: the zero level set stays


def test_a_whole_shape_keeps_its_zero_level_set() -> None:
    whole = two_boxes(-0.05)  # the leg reaches into the seat
    plain = volume_to_mesh(whole)
    assert piece_count(plain) == 1
    np.testing.assert_array_equal(volume_to_mesh(whole, join_gaps=0.1).vertices, plain.vertices)


def test_joining_takes_the_lowest_level_that_joins() -> None:
    narrow = two_boxes(0.06)
    joined = volume_to_mesh(narrow, join_gaps=0.1)
    # Joined at 0.03, the first level that reaches across, not at 0.1: the foot moves down by about 0.03.
    assert piece_count(joined) == 1
    assert -0.8 - 0.045 < joined.vertices[:, 2].min() < -0.8 - 0.015
    assert joined.volume > volume_to_mesh(narrow).volume


def test_bad_volumes_are_refused() -> None:
    from wavediff.models.errors import EmptySurface

    with pytest.raises(EmptySurface):
        volume_to_mesh(np.full((8, 8, 8), 0.1, dtype=np.float32), join_gaps=0.04)


def test_an_inversion_keeps_the_joined_surface_only_where_it_is_closer_to_the_input() -> None:
    """An input in pieces comes back in pieces when inverted faithfully, and joining it would thicken it;
    an input that is whole is closer joined."""
    narrow = two_boxes(0.06)
    plain, joined = volume_to_mesh(narrow), volume_to_mesh(narrow, join_gaps=0.04)
    assert joined.metadata["iso_level"] > 0

    def chamfer_to(mesh: trimesh.Trimesh, target: np.ndarray) -> float:
        return float(chamfer_distance(target, sample_surface(mesh, SURFACE_POINTS, seed=0)))

    for target, expected in ((plain, plain), (joined, joined)):
        surface = sample_surface(target, SURFACE_POINTS, seed=1)
        kept, cd = closer_surface(narrow, joined, chamfer_to(joined, surface), surface)
        assert piece_count(kept) == piece_count(expected)
        assert cd == pytest.approx(chamfer_to(expected, surface))


def sphere_tsdf(n: int, radius: float = 0.5) -> np.ndarray:
    axis = np.linspace(-1, 1, n)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"))
    return np.clip(np.linalg.norm(grid, axis=0) - radius, -0.1, 0.1).astype(np.float32)


@pytest.mark.parametrize("factor", [2, 3])
def test_cubic_upsampling_is_scipys_interpolating_spline(factor: int) -> None:
    from scipy import ndimage

    from wavediff.models.representation.upsample import cubic_upsample

    vol = two_boxes(0.06)[::2, ::2, ::2]  # 24³, sharp corners: the spline's filters all matter
    up = cubic_upsample(vol, factor)
    m = (vol.shape[0] - 1) * factor + 1
    assert up.shape == (m,) * 3 and up.dtype == np.float32
    expected = ndimage.zoom(vol.astype(np.float64), m / vol.shape[0], order=3, mode="mirror", grid_mode=False)
    np.testing.assert_allclose(up, expected, atol=1e-5)
    np.testing.assert_allclose(up[::factor, ::factor, ::factor], vol, atol=1e-5)  # it interpolates
    block = cubic_upsample(vol, factor, lo=(2, 0, 5), hi=(20, 9, 23))  # a block: the whole grid's spline
    np.testing.assert_array_equal(block, up[2 * factor:20 * factor + 1, :9 * factor + 1, 5 * factor:])
    bounded = cubic_upsample(vol, factor, bounded=True)
    assert (bounded != up).any()  # the spline overshoots next to the plateaus ...
    f, n = factor, vol.shape[0]
    for i, j, k in np.ndindex(n - 1, n - 1, n - 1):  # ... and is held inside each cell's range
        cell = vol[i:i + 2, j:j + 2, k:k + 2]
        block = bounded[i * f:(i + 1) * f, j * f:(j + 1) * f, k * f:(k + 1) * f]
        assert cell.min() - 1e-7 <= block.min() and block.max() <= cell.max() + 1e-7


def test_a_smoothed_surface_is_closer_and_no_larger() -> None:
    """A sphere on a coarse grid: the surface of the field's cubic spline at 3× lies closer to the true sphere
    than the grid's own marching cubes (mean distance of surface samples: 0.0020 against 0.0044), in no more
    triangles."""
    vol = sphere_tsdf(20)
    plain, smooth = volume_to_mesh(vol), volume_to_mesh(vol, upsample=3)

    def error(mesh: trimesh.Trimesh) -> float:
        return float(np.abs(np.linalg.norm(sample_surface(mesh, 20000, seed=0), axis=1) - 0.5).mean())

    assert error(smooth) < 0.6 * error(plain)
    assert len(smooth.faces) <= len(plain.faces)
    assert piece_count(smooth) == 1 and smooth.is_watertight and smooth.metadata["iso_level"] == 0.0


def test_a_smoothed_surface_stays_closed_where_the_spline_meets_the_level_at_a_sample() -> None:
    """Samples exactly at the level make marching cubes emit zero-area triangles; they are dropped, so the
    surface stays closed and in one piece."""
    vol = np.round(sphere_tsdf(20) * 40) / 40  # quantised: many samples exactly 0
    assert (vol == 0).sum() > 20
    smooth = volume_to_mesh(vol, upsample=2)
    assert smooth.is_watertight and piece_count(smooth) == 1 and (smooth.area_faces > 0).all()


def test_smoothing_keeps_the_level_joining_chose() -> None:
    joined = volume_to_mesh(two_boxes(0.06), join_gaps=0.04, upsample=2)
    assert joined.metadata["iso_level"] == pytest.approx(0.03)
    assert piece_count(joined) == 1


def test_upsampling_factors_are_bounded_everywhere() -> None:
    from pydantic import ValidationError

    from wavediff.client.contract import MAX_MESH_UPSAMPLE, InvertRequest
    from wavediff.models.config import get_preset
    from wavediff.models.representation import MAX_UPSAMPLE

    assert MAX_MESH_UPSAMPLE == MAX_UPSAMPLE
    for bad in (0, MAX_UPSAMPLE + 1):
        with pytest.raises(ValueError, match="upsample"):
            volume_to_mesh(sphere_tsdf(12), upsample=bad)
        with pytest.raises(ValueError, match="invert_mesh_upsample"):
            get_preset("tiny").with_(invert_mesh_upsample=bad)
        with pytest.raises(ValidationError):
            InvertRequest(mesh_upsample=bad)
    assert InvertRequest(mesh_upsample=MAX_UPSAMPLE).mesh_upsample == MAX_UPSAMPLE
