"""Hostile uploads (``tests/hostile_files.py``): refused from their headers with a message for users, never
a parser's exception; nothing outside the upload is read; the worker's sandbox bounds time and memory.
The same files through a real API, Redis and worker: ``tests/test_e2e_hostile.py``."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hostile_files import DEGENERATE, HOSTILE, POINT_CLOUDS, RAW, obj_external_references, obj_triangle_soup

from wavediff.client.errors import InvalidMesh, MeshTooComplex, MeshTooLarge
from wavediff.client.formats import sniff_format
from wavediff.client.mesh_check import check_mesh_file
from wavediff.models.errors import InvalidMesh as CoreInvalidMesh
from wavediff.models.representation.mesh_io import export_mesh, load_mesh
from wavediff.worker.sandbox import MeshSandbox, SandboxLimits


@pytest.mark.parametrize("hostile", [h for h in HOSTILE if h.status is not None], ids=lambda h: h.name)
def test_refused_from_the_header_with_a_readable_reason(hostile) -> None:
    data = hostile.make()
    tracemalloc.start()
    try:
        file_type = sniff_format(data)
        if hostile.status == 415:
            assert file_type is None
            return
        with pytest.raises(InvalidMesh) as info:
            check_mesh_file(data, file_type)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 * 2**20, peak  # headers only: nothing of what the header claims is parsed or allocated
    assert info.value.error_type == hostile.error_type
    assert not RAW.search(info.value.message), info.value.message
    # the worker checks the same before it parses (a job may come from a producer other than this API)
    with pytest.raises(Exception) as again:
        load_mesh(data)
    assert getattr(again.value, "error_type", None) == hostile.error_type


def test_too_many_faces_is_its_own_error() -> None:
    from hostile_files import obj_face_bomb

    with pytest.raises(MeshTooLarge, match="3,000,000 faces, over the limit of 2,000,000"):
        check_mesh_file(obj_face_bomb(), "obj")


def test_real_files_pass_the_checks(furniture_dir: Path) -> None:
    """No false alarms: every self-contained real furniture file passes."""
    files = [p for p in furniture_dir.rglob("*") if p.suffix in (".glb", ".obj", ".ply", ".stl", ".off")]
    assert files
    for path in files:
        data = path.read_bytes()
        check_mesh_file(data, sniff_format(data))


def test_a_parser_failure_reads_as_a_reason_not_an_exception() -> None:
    """A file that passes the structural checks but does not parse: the message names the format and
    what is accepted; the exception class goes to the log."""
    from hostile_files import _TRIANGLE, _glb, _triangle_doc

    doc = _triangle_doc(3, {"byteLength": 36})
    doc["accessors"][0]["componentType"] = 9999  # no such glTF type: the parser fails on it
    with pytest.raises(CoreInvalidMesh) as info:
        load_mesh(_glb(doc, _TRIANGLE))
    assert "could not be read as GLB" in info.value.args[0]
    assert not RAW.search(str(info.value)), str(info.value)


@pytest.mark.parametrize("hostile", DEGENERATE, ids=lambda h: h.name)
def test_degenerate_geometry_fails_with_a_sentence(hostile) -> None:
    """NaN/Inf vertices, faces that name missing vertices, only zero-area faces, a point cloud: what the worker
    runs on an upload (parse, validate, TSDF) fails with the job's error type and a reason for people; repeated
    faces and a double-sided plane are still surfaces and convert."""
    from wavediff.worker.sandbox import in_process_volume

    data = hostile.make()
    file_type = sniff_format(data)
    check_mesh_file(data, file_type)  # accepted at submission: the job tells
    if hostile.job_error is None:
        assert (in_process_volume(data, file_type, 32, 0.1).tsdf < 0).any()
        return
    with pytest.raises(Exception) as info:
        in_process_volume(data, file_type, 32, 0.1)
    error_type, phrase = hostile.job_error
    assert getattr(info.value, "error_type", None) == error_type, info.value
    assert phrase in str(info.value) and not RAW.search(str(info.value)), str(info.value)


def test_too_many_vertices_is_its_own_error() -> None:
    """More vertices than three per face of the face limit (a face never needs more) is too large to convert."""
    ply = trimesh.Trimesh(np.arange(120, dtype=float).reshape(40, 3) % 7, [[0, 1, 2]], process=False)
    with pytest.raises(CoreInvalidMesh, match="40 vertices, over the limit of 30") as info:
        load_mesh(export_mesh(ply, "ply"), max_faces=10)
    assert info.value.error_type == "mesh_too_large" and not RAW.search(str(info.value))


@pytest.mark.parametrize("hostile", POINT_CLOUDS, ids=lambda h: h.name)
def test_a_point_cloud_is_refused_at_submission_and_pointed_to_reconstruct(hostile) -> None:
    """PLY, OBJ, OFF and GLB point clouds: refused from their headers (422 ``point_cloud``), with the count of
    points and the route that takes them; the worker's parser says the same if one gets through."""
    data = hostile.make()
    with pytest.raises(InvalidMesh) as info:
        check_mesh_file(data, sniff_format(data))
    assert info.value.error_type == "point_cloud" and info.value.status == 422
    assert "send point clouds to /v1/reconstruct" in info.value.message and " points" in info.value.message
    with pytest.raises(CoreInvalidMesh, match="send point clouds to /v1/reconstruct") as core:
        load_mesh(data)
    assert core.value.error_type == "point_cloud"


def test_a_mesh_with_a_points_primitive_beside_its_triangles_is_no_point_cloud() -> None:
    from hostile_files import _glb, _triangle_doc

    doc = _triangle_doc(3, {"byteLength": 36})
    doc["meshes"][0]["primitives"].append({"attributes": {"POSITION": 0}, "mode": 0})
    data = _glb(doc, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes())
    check_mesh_file(data, "glb")


def test_latin1_obj_loads() -> None:
    from hostile_files import obj_latin1

    assert len(load_mesh(obj_latin1()).faces) == 4


def test_no_file_outside_the_upload_is_read(tmp_path: Path) -> None:
    """Parsing an OBJ that names MTL files, and a glTF that names buffers, on the server's disk opens none
    of them (an audit hook sees every open(); run in a child since hooks cannot be removed)."""
    secret = tmp_path / "secret.mtl"
    secret.write_text("newmtl a\nmap_Kd secret.png\n")
    (tmp_path / "secret.png").write_bytes(b"\x89PNG")
    obj = obj_external_references().replace(b"/etc/passwd", str(secret).encode())
    gltf = json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": str(tmp_path / "secret.bin"),
                                                                  "byteLength": 36}]}).encode()
    (tmp_path / "secret.bin").write_bytes(b"\0" * 36)
    script = textwrap.dedent(f"""
        import sys
        opened = []
        from wavediff.models.representation.mesh_io import load_mesh
        sys.addaudithook(lambda event, args: opened.append(str(args[0])) if event == "open" else None)
        load_mesh({obj!r})
        try:
            load_mesh({gltf!r})
        except Exception as exc:
            print("gltf:", getattr(exc, "error_type", type(exc).__name__))
        print("opened:", [p for p in opened if {str(tmp_path)!r} in p or p.startswith("/etc")])
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    assert "opened: []" in out.stdout, out.stdout + out.stderr
    assert "gltf: invalid_mesh" in out.stdout


# --- the worker's sandbox (a real child process) ------------------------------------------------------


@pytest.fixture(scope="module")
def sandbox():
    box = MeshSandbox(SandboxLimits(memory_mb=2048, timeout_s=3.0, threads=1))
    box.start()
    yield box
    box.close()


def test_sandbox_converts_a_mesh_like_the_worker_would(sandbox: MeshSandbox) -> None:
    from wavediff.worker.sandbox import in_process_volume

    data = export_mesh(trimesh.creation.icosphere(2), "obj")
    here, there = in_process_volume(data, "obj", 32, 0.1), sandbox.volume(data, "obj", 32, 0.1)
    assert there.faces == here.faces == 320
    assert (there.tsdf == here.tsdf).all() and (there.surface == here.surface).all()
    # a box hidden inside another: the visible-surface TSDF ignores its faces, in the child as here
    nested = trimesh.util.concatenate([trimesh.creation.box((1.0, 1.0, 1.0)), trimesh.creation.box((0.4, 0.4, 0.4))])
    data = export_mesh(nested, "obj")
    faces = sandbox.volume(data, "obj", 32, 0.1)
    here = in_process_volume(data, "obj", 32, 0.1, interior="visible")
    there = sandbox.volume(data, "obj", 32, 0.1, interior="visible")
    assert (there.tsdf == here.tsdf).all() and there.faces == faces.faces == 24
    # deeper where the hidden box's faces pulled the field toward 0, the same elsewhere
    assert (there.tsdf <= faces.tsdf).all() and (there.tsdf < faces.tsdf - 0.05).sum() > 100


def test_sandbox_times_out_then_serves_the_next_mesh(sandbox: MeshSandbox) -> None:
    soup = obj_triangle_soup(faces=200_000)
    t0 = time.monotonic()
    with pytest.raises(MeshTooComplex, match="longer than this worker's limit of 3 s"):
        sandbox.volume(soup, "obj", 64, 0.1)
    assert time.monotonic() - t0 < 60  # a hang guard: the soup alone takes over 600 s here at 64³
    restarts = sandbox.restarts
    assert sandbox.volume(export_mesh(trimesh.creation.box(), "obj"), "obj", 32, 0.1).faces == 12
    assert sandbox.restarts == restarts  # the fresh child served it


def test_sandbox_refuses_a_mesh_over_its_memory_budget(sandbox: MeshSandbox) -> None:
    """A legal 1.3 M-face mesh needs more than 900 MB to parse and convert: a typed failure, not an
    OOM-killed worker."""
    small = MeshSandbox(SandboxLimits(memory_mb=900, timeout_s=120, threads=1))
    try:
        big = export_mesh(trimesh.creation.icosphere(8), "ply")
        with pytest.raises(MeshTooComplex, match="memory budget of 900 MB"):
            small.volume(big, "ply", 64, 0.1)
        assert small.volume(export_mesh(trimesh.creation.box(), "ply"), "ply", 32, 0.1).faces == 12
    finally:
        small.close()


def test_sandbox_passes_typed_errors_through(sandbox: MeshSandbox) -> None:
    with pytest.raises(InvalidMesh, match="no faces") as info:
        sandbox.volume(b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "obj", 32, 0.1)
    assert info.value.error_type == "point_cloud"  # its own type, passed through
    restarts = sandbox.restarts
    for hostile in DEGENERATE:  # each fails or converts in the child, which stays up and serves the next
        data = hostile.make()
        try:
            sandbox.volume(data, sniff_format(data), 32, 0.1)
        except InvalidMesh as exc:
            assert hostile.job_error is not None and hostile.job_error[1] in exc.message, (hostile.name, exc)
        else:
            assert hostile.job_error is None, hostile.name
    assert sandbox.volume(export_mesh(trimesh.creation.box(), "obj"), "obj", 32, 0.1).faces == 12
    assert sandbox.restarts == restarts
