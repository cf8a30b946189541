"""The numpy renderer: coverage against an analytic silhouette, depth order, orientation, speed, grids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial import ConvexHull

from wavediff.models.evaluation.render import BACKGROUND, project, render_grid, render_mesh, render_points, save_png


def _foreground(img: np.ndarray) -> np.ndarray:
    return np.any(img != np.asarray(BACKGROUND, dtype=np.uint8), axis=2)


def _quad(z: float, half: float) -> trimesh.Trimesh:
    """A square facing +z at depth z."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)


def test_cube_silhouette_matches_projected_hull_area() -> None:
    size = 200
    cube = trimesh.creation.box((1.0, 1.0, 1.0))
    img = render_mesh(cube, size, supersample=1)
    assert img.shape == (size, size, 3) and img.dtype == np.uint8
    corners = project(np.array(list(np.ndindex(2, 2, 2)), dtype=float) - 0.5, size)
    hull_area = ConvexHull(corners[:, :2]).volume  # in 2-D, 'volume' is the area
    assert _foreground(img).sum() == pytest.approx(hull_area, rel=0.02)
    assert not _foreground(img)[[0, -1]].any() and not _foreground(img)[:, [0, -1]].any()


def test_three_visible_cube_faces_are_shaded_differently() -> None:
    img = render_mesh(trimesh.creation.box((1.0, 1.0, 1.0)), 200, supersample=1)
    shades = {tuple(c) for c in img[_foreground(img)]}
    assert len(shades) == 3  # flat shading: one colour per visible face, all different


def test_depth_test_is_order_independent() -> None:
    near, far = _quad(0.5, 0.3), _quad(-0.5, 0.6)  # the camera is on the +z side (front)
    both = trimesh.util.concatenate([far, near])
    red, blue = [255, 0, 0], [0, 0, 255]
    for mesh, colors in ((both, [blue, blue, red, red]),
                         (trimesh.util.concatenate([near, far]), [red, red, blue, blue])):
        img = render_mesh(mesh, 128, face_colors=np.array(colors, dtype=np.uint8), supersample=1)
        cx, cy = project(np.array([[0.0, 0.0, 0.5]]), 128)[0, :2].astype(int)
        r, g, b = img[cy, cx].astype(int)
        assert r > 0 and g == 0 and b == 0  # the near red square wins at its centre
        assert (img[..., 2] > 0).any()  # the far blue square shows around it


def test_y_is_up_in_the_image() -> None:
    top = trimesh.creation.box((0.4, 0.4, 0.4), trimesh.transformations.translation_matrix([0, 0.7, 0]))
    rows = np.flatnonzero(_foreground(render_mesh(top, 128)).any(axis=1))
    assert rows.max() < 64  # entirely in the upper half


def test_meshes_outside_the_frame_are_fitted_not_clipped() -> None:
    big = trimesh.creation.box((6.0, 1.0, 1.0))
    fg = _foreground(render_mesh(big, 128))
    assert fg.any() and not fg[[0, -1]].any() and not fg[:, [0, -1]].any()


def test_20k_faces_render_their_whole_outline() -> None:
    """Speed is measured by benchmarks/bench_render.py, not here."""
    sphere = trimesh.creation.icosphere(subdivisions=5)  # 20,480 faces
    assert len(sphere.faces) >= 20_000
    img = render_mesh(sphere, 256)
    disk = ConvexHull(project(sphere.vertices, 256)[:, :2]).volume  # the projected outline's area
    assert _foreground(img).sum() == pytest.approx(disk, rel=0.03)


def test_points_and_grid_with_labels(tmp_path: Path) -> None:
    pts = np.random.default_rng(0).normal(size=(500, 3)) * 0.3
    assert _foreground(render_points(pts, 96)).sum() > 200
    meshes = [trimesh.creation.box((1, 1, 1)), pts, trimesh.creation.icosphere(2)]
    grid = render_grid(meshes, cols=2, size=96, labels=["box", "points", "a label far too long to fit here"])
    strip = grid.shape[0] // 2 - 96
    assert grid.shape == (2 * (96 + strip), 192, 3) and strip > 0
    assert (grid[96: 96 + strip, :96] < 128).any()  # the label text is drawn under the first tile
    assert (grid[96 + strip:, 96:] == 255).all()  # the fourth cell is empty
    with pytest.raises(ValueError):
        render_grid(meshes, cols=2, labels=["one"])
    path = save_png(grid, tmp_path / "sub" / "grid.png")
    assert np.array_equal(np.asarray(Image.open(path).convert("RGB")), grid)
