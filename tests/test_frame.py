"""The up axis and the result frame (wavediff.models.representation.frame): the six rotations are proper and
take their axis to +y with the documented front, the 4×4 maps the upload onto the model frame and back, +y
changes nothing, and coordinates from 1e-6 to 1e6 normalise the same."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import get_args

import numpy as np
import pytest
from pydantic import ValidationError

from wavediff.client.contract import (
    InvertRequest,
    MeshSource,
    ReconstructRequest,
    ResultInfo,
    StoredMeshSource,
    UpAxis,
)

trimesh = pytest.importorskip("trimesh")
frame = pytest.importorskip("wavediff.models.representation.frame")

AXES = {"x": 0, "y": 1, "z": 2}
# up -> the upload's axis that becomes the model's front (+z): the table in frame.py's docstring
FRONTS = {"+y": "+z", "-y": "-z", "+z": "-y", "-z": "+y", "+x": "+z", "-x": "+z"}


def axis(name: str) -> np.ndarray:
    out = np.zeros(3)
    out[AXES[name[1]]] = 1.0 if name[0] == "+" else -1.0
    return out


def lopsided() -> trimesh.Trimesh:
    """A shape with no symmetry to hide a wrong axis: a 1 × 2 × 3 box and a small box on one corner, far
    from the origin."""
    mesh = trimesh.util.concatenate([trimesh.creation.box(extents=(1.0, 2.0, 3.0)),
                                     trimesh.creation.box(extents=(0.2, 0.2, 0.2)).apply_translation((0.6, 1.1, 1.6))])
    return mesh.apply_translation((5.0, -6.0, 7.0))


def homogeneous(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    return (np.c_[points, np.ones(len(points))] @ np.asarray(matrix).T)[:, :3]


@pytest.mark.parametrize("up", sorted(frame.UP_ROTATIONS))
def test_each_up_is_a_proper_rotation_to_y_with_the_documented_front(up: str) -> None:
    rotation = frame.up_rotation(up)
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(rotation) == pytest.approx(1.0)  # a turn, never a mirror: winding is kept
    np.testing.assert_array_equal(rotation @ axis(up), [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(rotation @ axis(FRONTS[up]), [0.0, 0.0, 1.0])


def test_the_contract_and_the_rotations_name_the_same_axes() -> None:
    assert set(get_args(UpAxis)) == set(frame.UP_ROTATIONS)
    with pytest.raises(ValueError, match="up must be one of"):
        frame.up_rotation("z")


def test_z_up_is_what_blender_s_gltf_export_does() -> None:
    """Blender's "+Y up" export writes (x, y, z) as (x, z, -y): a z-up file and its glTF land alike."""
    point = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(frame.up_rotation("+z") @ point, [1.0, 3.0, -2.0])


def test_plus_y_is_exactly_today_s_normalisation() -> None:
    from wavediff.models.representation.mesh_io import normalize_mesh

    mesh = lopsided()
    normalised, matrix = frame.to_model_frame(mesh, "+y")
    np.testing.assert_array_equal(normalised.vertices, normalize_mesh(mesh).vertices)  # bit for bit
    np.testing.assert_array_equal(matrix[:3, :3], np.eye(3) * matrix[0, 0])


@pytest.mark.parametrize("up", sorted(frame.UP_ROTATIONS))
def test_the_matrix_maps_the_upload_onto_the_model_frame_and_back(up: str) -> None:
    mesh = lopsided()
    normalised, matrix = frame.to_model_frame(mesh, up)
    np.testing.assert_allclose(homogeneous(matrix, mesh.vertices), normalised.vertices, atol=1e-12)
    lo, hi = normalised.bounds
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    assert (hi - lo).max() == pytest.approx(1.8)
    # the upload's up axis is the model's y (the long side along z stands up for +z and -z)
    assert (hi - lo)[1] == pytest.approx(mesh.extents[AXES[up[1]]] * 1.8 / mesh.extents.max())
    np.testing.assert_array_equal(matrix[3], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(frame.inverse(matrix) @ matrix, np.eye(4), atol=1e-12)
    back = frame.to_input_frame(normalised, matrix)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-12)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    assert back.volume == pytest.approx(mesh.volume) and back.volume > 0  # outward winding kept
    assert normalised.volume > 0


def test_the_matrix_travels_as_json_rows_exactly() -> None:
    _, matrix = frame.to_model_frame(lopsided(), "-x")
    rows = json.loads(json.dumps(frame.as_rows(matrix)))
    assert len(rows) == 4 and all(len(r) == 4 for r in rows)
    np.testing.assert_array_equal(np.array(rows), matrix)
    assert ResultInfo(index=0, url="/r", model_from_input=rows, frame="input").model_from_input == rows


def test_a_result_keeps_its_metadata_in_the_input_frame() -> None:
    normalised, matrix = frame.to_model_frame(lopsided(), "+z")
    normalised.metadata["iso_level"] = 0.02
    assert frame.to_input_frame(normalised, matrix).metadata["iso_level"] == 0.02


@pytest.mark.parametrize("up", ["+y", "+z", "-x"])
def test_a_cloud_s_matrix_is_the_encoder_s_normalisation(up: str) -> None:
    from wavediff.models.representation.inputs import normalize_cloud

    points = np.random.default_rng(0).normal(size=(500, 3)) * (10.0, 20.0, 30.0) + (100.0, 0.0, -50.0)
    turned, matrix = frame.cloud_to_model(points, up)
    np.testing.assert_allclose(normalize_cloud(turned), homogeneous(matrix, points), atol=1e-6)  # float32 there


def _binary_ply(mesh: trimesh.Trimesh) -> bytes:
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(mesh.vertices)}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {len(mesh.faces)}\n"
            "property list uchar int vertex_indices\nend_header\n").encode()
    faces = b"".join(struct.pack("<B3i", 3, *f) for f in mesh.faces)
    return head + mesh.vertices.astype("<f4").tobytes() + faces


def _obj(mesh: trimesh.Trimesh) -> bytes:
    """OBJ with 17 significant digits: the text keeps every scale (trimesh's own export rounds to 8 decimals)."""
    lines = [f"v {x:.17e} {y:.17e} {z:.17e}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    return ("\n".join(lines) + "\n").encode()


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1.0, 1e3, 1e6])
@pytest.mark.parametrize("fmt", ["ply", "stl", "obj"])
def test_coordinates_from_a_micrometre_to_a_thousand_kilometres_normalise_the_same(scale: float, fmt: str) -> None:
    """Units are normalised away: the same shape in any unit, far from the origin (three sizes away), gives
    the same model-frame mesh, up to the file's own float32 rounding; and M maps the file onto it."""
    shape = lopsided()
    reference, _ = frame.to_model_frame(shape, "+z")
    mesh = shape.copy().apply_scale(scale).apply_translation(np.array([3.0, -2.0, 1.0]) * 3.0 * scale)
    data = {"ply": _binary_ply, "obj": _obj, "stl": lambda m: m.export(file_type="stl")}[fmt](mesh)
    loaded, matrix = frame.load_in_model_frame(data, file_type=fmt, up="+z")
    gaps = np.linalg.norm(loaded.vertices[:, None] - reference.vertices[None], axis=2)  # STL is a soup: sets
    assert gaps.min(axis=1).max() < 2e-6 and gaps.min(axis=0).max() < 2e-6
    raw = trimesh.load(io.BytesIO(data), file_type=fmt, process=False, force="mesh")
    np.testing.assert_allclose(homogeneous(matrix, raw.vertices), loaded.vertices, atol=1e-9)


@pytest.mark.parametrize("scale", [1e-6, 1e6])
def test_the_tsdf_of_an_upload_does_not_depend_on_its_units(scale: float) -> None:
    from wavediff.models.representation.upload import mesh_volume

    shape = lopsided()
    reference = mesh_volume(_binary_ply(shape), "ply", 16, 0.1, up="-z")
    volume = mesh_volume(_binary_ply(shape.copy().apply_scale(scale)), "ply", 16, 0.1, up="-z")
    np.testing.assert_allclose(volume.tsdf, reference.tsdf, atol=1e-5)
    np.testing.assert_allclose(volume.surface, reference.surface, atol=1e-5)
    assert volume.model_from_input is not None
    np.testing.assert_allclose(volume.model_from_input[:3, :3] * scale, reference.model_from_input[:3, :3], rtol=1e-6)


def test_up_and_frame_are_validated_in_the_contract() -> None:
    assert InvertRequest().up == "+y" and InvertRequest().frame == "input"
    assert InvertRequest.model_validate({"up": "-z", "frame": "model"}, context={"form": True}).up == "-z"
    for bad in ({"up": "z"}, {"up": "+Z"}, {"up": "up"}, {"frame": "world"}):
        with pytest.raises(ValidationError):
            InvertRequest.model_validate(bad, context={"form": True})
        with pytest.raises(ValidationError):
            ReconstructRequest.model_validate(bad, context={"form": True})
    assert MeshSource(mesh="AAAA", up="+x").up == "+x"
    with pytest.raises(ValidationError):
        MeshSource(mesh="AAAA", up="x")
    assert StoredMeshSource.model_validate({"upload": {"offset": 0, "size": 1, "file_type": "obj"}}).up == "+y"


def test_the_sdk_validates_up_before_sending() -> None:
    from wavediff.client.errors import ValidationFailed
    from wavediff.client.sdk import _options, mesh_source

    with pytest.raises(ValidationFailed):
        _options(InvertRequest, up="sideways")
    assert mesh_source(b"v 0 0 0\n", up="+z")["up"] == "+z"


def test_the_cli_reads_a_file_with_its_up_axis(tmp_path: Path) -> None:
    """``wavediff tsdf --up +z`` of a z-up file is the TSDF of the y-up original; a bad axis is a usage error."""
    from typer.testing import CliRunner

    from wavediff.cli import app

    upright = lopsided()
    z_up = upright.copy().apply_transform(np.r_[np.c_[frame.up_rotation("+z").T, np.zeros(3)], [[0, 0, 0, 1]]])
    for name, mesh in (("upright.ply", upright), ("z_up.ply", z_up)):
        (tmp_path / name).write_bytes(_binary_ply(mesh))
    runner = CliRunner()
    for name, up in (("upright.ply", "+y"), ("z_up.ply", "+z")):
        out = str(tmp_path / f"{up}.npy")
        result = runner.invoke(app, ["tsdf", str(tmp_path / name), "-r", "12", "--up", up, "-o", out])
        assert result.exit_code == 0, result.output
    np.testing.assert_allclose(np.load(tmp_path / "+z.npy"), np.load(tmp_path / "+y.npy"), atol=1e-6)
    bad = runner.invoke(app, ["tsdf", str(tmp_path / "z_up.ply"), "--up", "z", "-o", str(tmp_path / "x.npy")])
    assert bad.exit_code == 2 and "not one of" in bad.output


@pytest.mark.parametrize("up", ["+y", "-y", "+x", "-x", "+z", "-z"])
def test_turning_the_grid_is_reading_the_upload_with_that_up(up: str) -> None:
    """up=auto computes one TSDF and turns its grid for each candidate: the same field, surface sample and
    4×4 as reading the upload with that up (the normalisation commutes with 90° turns)."""
    from wavediff.models.inference.orientation import turn_volume
    from wavediff.worker.sandbox import in_process_volume

    data = trimesh.creation.box(extents=(0.6, 1.0, 0.3)).export(file_type="ply")
    upright = in_process_volume(data, "ply", 24, 0.1)
    read = in_process_volume(data, "ply", 24, 0.1, up=up)
    turned = turn_volume(upright, up)
    np.testing.assert_allclose(turned.tsdf, read.tsdf, atol=1e-6)
    np.testing.assert_allclose(turned.model_from_input, read.model_from_input, atol=1e-12)
    np.testing.assert_allclose(np.sort(turned.surface, axis=0), np.sort(read.surface, axis=0), atol=1e-5)


def test_only_quarter_turns_turn_a_grid() -> None:
    from wavediff.models.inference.orientation import rotate_volume

    c, s = np.cos(0.3), np.sin(0.3)
    with pytest.raises(ValueError, match="signed permutations"):
        rotate_volume(np.zeros((4, 4, 4)), np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]))
