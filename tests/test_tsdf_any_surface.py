"""A solid from any surface (issue 37 §1): open, single-sided, double-sided, thin, floating and interpenetrating
meshes (``models/data/hardset.py``) all give a TSDF whose zero level set lies near the input, and a closed,
well-oriented mesh keeps exactly the field it had. Small grids and fixed seeds: fast and deterministic."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh

from wavediff.models.data import hardset
from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.representation.mesh_io import load_normalized, normalize_mesh
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.narrowband import loose_faces
from wavediff.models.representation.tsdf import SHELL, compute_tsdf, winding_number, winding_surface

N = 48
POINTS = 4096


def cd_x1e3(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    return 1e3 * float(chamfer_distance(sample_surface(a, POINTS, seed=0), sample_surface(b, POINTS, seed=1)))


def surface_of(mesh: trimesh.Trimesh, n: int = N) -> trimesh.Trimesh:
    """The zero level set of the mesh's TSDF (EmptySurface if the field has none)."""
    return volume_to_mesh(compute_tsdf(mesh, n))


# What each variant is compared with: holes are capped, so against the closed original; every other variant
# against its own surface (a plane stays a thin plate; nothing can guess the box it came from).
AGAINST_ORIGINAL = {"holes", "open_side"}


def bound(n: int = N, holes: bool = False) -> float:
    """CD×10³ within which the surface must lie at n³. A plane comes back as a plate whose faces lie t = SHELL
    voxels off it, which alone costs about 2·t² (3.6 at 48³, where a voxel is 0.043 wide); the closed originals
    themselves cost 0.7-1.7 here. A hole's cap is the winding number's w = 1/2 surface, which bends inward where the
    hole is as wide as the part is thick (kaykit_table_medium's top without half of its upper face), hence 1 more."""
    t = SHELL * 2 / (n - 1)
    return 2e3 * t**2 + 2.5 + (1.0 if holes else 0.0)


@pytest.mark.parametrize("variant", sorted(hardset.VARIANTS))
def test_variants_of_a_box_chair(variant: str) -> None:
    closed = hardset.box_chair()
    hard = hardset.VARIANTS[variant](closed)
    reference = closed if variant in AGAINST_ORIGINAL else hard
    assert cd_x1e3(reference, surface_of(hard)) < bound(holes=variant in AGAINST_ORIGINAL)


@pytest.mark.parametrize("name", sorted(hardset.GENERATED))
def test_generated_cases(name: str) -> None:
    hard = hardset.GENERATED[name][0]()
    assert cd_x1e3(hard, surface_of(hard)) < bound()


@pytest.mark.parametrize("variant", sorted(hardset.VARIANTS))
@pytest.mark.parametrize("name", ["kenney_chair.glb", "kaykit_chair_a.glb", "kaykit_table_medium.glb"])
def test_variants_of_real_furniture(furniture_dir: Path, name: str, variant: str) -> None:
    closed = load_normalized(furniture_dir / name)
    hard = hardset.VARIANTS[variant](closed)
    reference = closed if variant in AGAINST_ORIGINAL else hard
    assert cd_x1e3(reference, surface_of(hard)) < bound(holes=variant in AGAINST_ORIGINAL)


def test_before_any_solid_these_were_empty(furniture_dir: Path) -> None:
    """Without the shell a single-sided chair has no inside at all (the TSDF was empty); with it, a surface."""
    hard = hardset.single_sided(load_normalized(furniture_dir / "kenney_chair.glb"))
    assert (compute_tsdf(hard, N, shell=0) > 0).all()
    assert (compute_tsdf(hard, N) < 0).any()


def one_triangle() -> trimesh.Trimesh:
    return trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])


def sliver_tetrahedron() -> trimesh.Trimesh:
    """Closed and outward, 10⁻⁴ high: no voxel anywhere near its inside."""
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 1e-4]]
    return trimesh.Trimesh(v, [[0, 2, 1], [0, 1, 3], [1, 2, 3], [2, 0, 3]])


def tiny_cubes() -> trimesh.Trimesh:
    """Three closed cubes a fifth of a 32³ voxel wide, far apart."""
    move = trimesh.transformations.translation_matrix
    return trimesh.util.concatenate([trimesh.creation.box((0.01,) * 3, move((x, 0.3 * x, 0))) for x in (-1, 0, 1)])


@pytest.mark.parametrize("make", [one_triangle, sliver_tetrahedron, tiny_cubes], ids=lambda f: f.__name__)
def test_degenerate_but_real_surfaces_are_not_empty(make: Callable[[], trimesh.Trimesh]) -> None:
    mesh = normalize_mesh(make())
    assert cd_x1e3(mesh, surface_of(mesh, 32)) < bound(32)


@pytest.mark.parametrize("source", ["box_chair", "kenney_chair.glb", "kenney_table.glb"])
def test_double_sided_gives_exactly_the_single_sided_field(request: pytest.FixtureRequest, source: str) -> None:
    """Every face stored twice with opposite winding (in a random order, the copy on its own vertices) gives
    the very field of the mesh stored once: one face of each twin pair is kept, oriented outward."""
    if source == "box_chair":
        mesh = hardset.box_chair()
    else:
        mesh = load_normalized(request.getfixturevalue("furniture_dir") / source)
    doubled = hardset.double_sided(mesh, seed=3)
    assert np.abs(winding_number(np.array([[0.0, -0.5, 0.0]]), doubled)).max() < 0.01  # the twins cancel
    np.testing.assert_array_equal(compute_tsdf(doubled, N), compute_tsdf(normalize_mesh(mesh), N))


def test_double_sided_box_is_kept_once_and_outward() -> None:
    box = trimesh.creation.box((1.0, 0.8, 0.6))
    doubled = hardset.double_sided(box, seed=1)
    surface = winding_surface(doubled.vertices, doubled.faces)
    assert len(surface.faces) == 12 and surface.closed
    assert trimesh.Trimesh(surface.vertices, surface.faces, process=False).volume > 0


def test_boxes_sharing_a_face_keep_their_twins() -> None:
    """Two closed boxes that touch on one face store it twice, reversed: those twins are no double-sided
    part, they cancel exactly where the face bounds nothing, and the inside is the union's."""
    left = trimesh.creation.box((0.9, 0.9, 0.9), trimesh.transformations.translation_matrix((-0.45, 0, 0)))
    right = trimesh.creation.box((0.9, 0.9, 0.9), trimesh.transformations.translation_matrix((0.45, 0, 0)))
    glued = trimesh.util.concatenate([left, right])
    surface = winding_surface(glued.vertices, glued.faces)
    assert len(surface.faces) == 24
    whole = trimesh.creation.box((1.8, 0.9, 0.9))
    np.testing.assert_array_equal(compute_tsdf(glued, 34) < 0, compute_tsdf(whole, 34) < 0)  # no face on a grid plane


@pytest.mark.parametrize("name", ["kenney_chair.glb", "kaykit_armchair.glb", "kenney_table.glb"])
def test_closed_meshes_show_every_face(furniture_dir: Path, name: str) -> None:
    """A closed, outward mesh whose parts the grid shows has no loose face, so no shell changes its field:
    it is the winding number's field exactly (the per-voxel parity is ``tests/test_narrowband.py``)."""
    mesh = load_normalized(furniture_dir / name)
    for n in (41, 64):
        sdf = compute_tsdf(mesh, n)
        assert not loose_faces(mesh.vertices, mesh.faces, sdf < 0, 2).any()
        np.testing.assert_array_equal(sdf, compute_tsdf(mesh, n, shell=0))


def test_the_shell_is_a_plate_around_a_plane() -> None:
    """A single-sided square: a plate from −t to +t (t = SHELL voxels), the union's exact field around it."""
    n = 33
    h = 2 / (n - 1)
    t = SHELL * h
    quad = trimesh.Trimesh([[-0.9, -0.9, 0.3 * h], [0.9, -0.9, 0.3 * h], [0.9, 0.9, 0.3 * h], [-0.9, 0.9, 0.3 * h]],
                           [[0, 1, 2], [0, 2, 3]], process=False)
    z = -1 + np.arange(n) * h
    expected = np.minimum(np.abs(z - 0.3 * h), 0.1 + t) - t
    np.testing.assert_allclose(compute_tsdf(quad, n)[16, 16], expected, atol=1e-6)


@pytest.mark.parametrize("shell", [0.5, 0.25])
def test_a_thinner_shell_still_keeps_every_part(shell: float) -> None:
    """Below √3/2 of a voxel a part can fall between voxels: its nearest voxel is kept inside."""
    mesh = normalize_mesh(tiny_cubes())
    sdf = compute_tsdf(mesh, 32, shell=shell)
    assert cd_x1e3(mesh, volume_to_mesh(sdf)) < bound(32)
