"""Mesh loading, validation, normalisation, export."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from wavediff.client.formats import sniff_format
from wavediff.models.errors import InvalidMesh, MeshTooLarge
from wavediff.models.representation.mesh_io import export_mesh, load_mesh, load_normalized, normalize_mesh


def test_normalisation_convention() -> None:
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    box.apply_translation((5, -3, 1))
    m = normalize_mesh(box)
    lo, hi = m.bounds
    np.testing.assert_allclose(hi - lo, [1.8, 0.9, 0.45], atol=1e-9)
    np.testing.assert_allclose((hi + lo) / 2, 0, atol=1e-9)


@pytest.mark.parametrize("fmt", ["glb", "obj", "ply", "stl", "off"])
def test_export_roundtrip_and_sniff(fmt: str) -> None:
    data = export_mesh(trimesh.creation.icosphere(2), fmt)
    assert sniff_format(data) == fmt
    m = load_mesh(data)
    assert len(m.faces) == 320


def test_scene_transforms_applied_and_merged() -> None:
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(), transform=trimesh.transformations.translation_matrix((3, 0, 0)))
    scene.add_geometry(trimesh.creation.box())
    m = load_mesh(scene.export(file_type="glb"))
    assert len(m.faces) == 24
    np.testing.assert_allclose(m.bounds[1][0], 3.5, atol=1e-6)


def test_rejections() -> None:
    with pytest.raises(InvalidMesh, match="no faces"):
        load_mesh(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(InvalidMesh, match="NaN"):
        load_mesh(b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(InvalidMesh, match="zero extent"):
        load_mesh(b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n")
    with pytest.raises(MeshTooLarge):
        load_mesh(export_mesh(trimesh.creation.icosphere(2), "obj"), max_faces=100)
    with pytest.raises(InvalidMesh, match="binary data of no mesh format"):
        load_mesh(b"\x00\x01garbage" * 10)
    with pytest.raises(InvalidMesh, match="text in no mesh format"):
        load_mesh(b"hello, this is not a mesh\n" * 10)


def test_real_furniture_loads(furniture_dir) -> None:
    files = sorted(furniture_dir.glob("*.glb"))[:5] + sorted(furniture_dir.glob("polyhaven_*/*.gltf"))[:1]
    assert files
    for f in files:
        m = load_normalized(f)
        assert len(m.faces) > 0
        np.testing.assert_allclose((m.bounds[1] - m.bounds[0]).max(), 1.8, atol=1e-6)


def test_awkward_files_load_or_raise_typed(awkward_dir) -> None:
    for f in sorted(awkward_dir.iterdir()):
        if f.suffix.lower() not in {".obj", ".ply", ".stl", ".off", ".glb", ".gltf"}:
            continue
        try:
            m = load_mesh(f.read_bytes())
        except InvalidMesh as exc:
            assert str(exc)
        else:
            assert len(m.faces) > 0 and np.isfinite(m.vertices).all()
