"""Generators of hostile upload files: each returns the file's bytes, small enough to make in a test, and
built to make a trusting parser allocate, loop or read outside the upload.

:data:`HOSTILE` names each with what the service must answer: the HTTP status at submission, or
``None`` where the file is well-formed enough to be accepted: its job then succeeds (the geometry is fine
and nothing it references is read) or fails with one of :data:`JOB_ERRORS`.
"""

from __future__ import annotations

import base64
import io
import json
import re
import struct
import zipfile
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# What a message for users must not contain: exception class names, tracebacks, reprs of internals.
RAW = re.compile(r"\b\w+(Error|Exception)\b|Traceback|NoneType|object is not|\bat 0x[0-9a-f]+")
JOB_ERRORS = {"invalid_mesh", "point_cloud", "mesh_too_large", "mesh_too_complex", "empty_surface", "job_timeout"}


def _glb(doc: dict, binary: bytes = b"") -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    binary += b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    if binary:
        chunks += struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def _triangle_doc(count: int, buffer: dict, nodes: list[dict] | None = None, scenes: list[dict] | None = None
                  ) -> dict:
    return {"asset": {"version": "2.0"}, "buffers": [buffer],
            "bufferViews": [{"buffer": 0, "byteLength": 36}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3",
                           "min": [0, 0, 0], "max": [1, 1, 0]}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
            "nodes": nodes if nodes is not None else [{"mesh": 0}],
            "scenes": scenes if scenes is not None else [{"nodes": [0]}], "scene": 0}


_TRIANGLE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()


def glb_accessor_bomb() -> bytes:
    """An accessor that claims 10⁹ vertices over a 36-byte buffer."""
    return _glb(_triangle_doc(10**9, {"byteLength": 36}), _TRIANGLE)


def glb_instancing_bomb() -> bytes:
    """A 100 000-triangle mesh placed by 1000 nodes: 10⁸ triangles once the scene is flattened."""
    tris = 100_000
    doc = _triangle_doc(3, {"byteLength": 36})
    doc["accessors"].append({"bufferView": 1, "componentType": 5125, "count": 3 * tris, "type": "SCALAR"})
    doc["bufferViews"].append({"buffer": 0, "byteOffset": 36, "byteLength": 12 * tris})
    doc["buffers"][0]["byteLength"] = 36 + 12 * tris
    doc["meshes"][0]["primitives"][0]["indices"] = 1
    doc["nodes"] = [{"children": list(range(1, 1001))}] + [{"mesh": 0} for _ in range(1000)]
    return _glb(doc, _TRIANGLE + np.zeros(3 * tris, np.uint32).tobytes())


def glb_ten_million_faces() -> bytes:
    """10⁷ triangles within the 32 MB upload cap: one-byte indices (30 MB) over three vertices."""
    faces = 10_000_000
    doc = _triangle_doc(3, {"byteLength": 36 + 3 * faces})
    doc["accessors"].append({"bufferView": 1, "componentType": 5121, "count": 3 * faces, "type": "SCALAR"})
    doc["bufferViews"].append({"buffer": 0, "byteOffset": 36, "byteLength": 3 * faces})
    doc["meshes"][0]["primitives"][0]["indices"] = 1
    return _glb(doc, _TRIANGLE + np.tile(np.array([0, 1, 2], np.uint8), faces).tobytes())


def glb_node_cycle() -> bytes:
    """Node 0 → 1 → 0."""
    return _glb(_triangle_doc(3, {"byteLength": 36}, nodes=[{"mesh": 0, "children": [1]}, {"children": [0]}]),
                _TRIANGLE)


def glb_deep_nesting() -> bytes:
    """A chain of 10 000 nested nodes."""
    nodes = [{"children": [i + 1]} for i in range(10_000)] + [{"mesh": 0}]
    return _glb(_triangle_doc(3, {"byteLength": 36}, nodes=nodes), _TRIANGLE)


def gltf_external_buffer() -> bytes:
    """A glTF whose buffer is a file on the server's disk."""
    return json.dumps(_triangle_doc(3, {"uri": "/etc/passwd", "byteLength": 36})).encode()


def gltf_deep_json() -> bytes:
    """A glTF JSON nested 100 000 levels deep (a recursive parser's stack)."""
    return b'{"asset": {"version": "2.0"}, "extras": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"


def ply_lying_header() -> bytes:
    """A binary PLY whose header claims 10⁸ vertices and 10⁶ faces over 3 vertices of data."""
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 100000000\nproperty float x\n"
              b"property float y\nproperty float z\nelement face 1000000\nproperty list uchar int vertex_indices\n"
              b"end_header\n")
    return header + _TRIANGLE + struct.pack("<B3i", 3, 0, 1, 2)


def ply_face_bomb() -> bytes:
    """An ASCII PLY whose header claims 10⁹ faces."""
    return (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            b"element face 1000000000\nproperty list uchar int vertex_indices\nend_header\n"
            b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")


def stl_count_bomb() -> bytes:
    """A binary STL whose header claims 2³² - 1 triangles over one."""
    return b"\0" * 80 + struct.pack("<I", 2**32 - 1) + struct.pack("<12fH", *([0.0] * 3), 0, 0, 0, 1, 0, 0, 0, 1, 0, 0)


def off_lying_header() -> bytes:
    return b"OFF\n3000000 1000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"


def obj_face_bomb() -> bytes:
    """3 vertices and 3 million faces within the upload cap (each face a short line)."""
    return b"v 0 0 0\nv 1 0 0\nv 0 1 0\n" + b"f 1 2 3\n" * 3_000_000


def obj_triangle_soup(faces: int = 200_000, seed: int = 0) -> bytes:
    """A legal OBJ of random triangles spanning the whole volume: cheap to parse, expensive to turn into
    a distance field (every voxel is near thousands of faces)."""
    rng = np.random.default_rng(seed)
    verts = rng.uniform(-1, 1, (500, 3))
    idx = rng.integers(1, 501, (faces, 3))
    out = io.StringIO()
    np.savetxt(out, verts, fmt="v %.3f %.3f %.3f")
    np.savetxt(out, idx, fmt="f %d %d %d")
    return out.getvalue().encode()


def obj_external_references() -> bytes:
    """Valid geometry that names an absolute MTL path and textures outside the upload."""
    return (b"mtllib /etc/passwd\nmtllib ../../../../etc/shadow\nusemtl a\n"
            b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")


def obj_latin1() -> bytes:
    """An OBJ whose comments and names are Latin-1, not UTF-8."""
    return ("# chaise dessinée à la main\no chaise_é\n".encode("latin-1")
            + b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")


def zip_named_glb() -> bytes:
    """A zip archive (of a valid OBJ), as a file named chair.glb."""
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("chair.obj", obj_external_references())
    return out.getvalue()


def gltf_data_uri_lie() -> bytes:
    """A glTF with an embedded buffer shorter than its accessor needs."""
    uri = "data:application/octet-stream;base64," + base64.b64encode(_TRIANGLE[:24]).decode()
    doc = _triangle_doc(3, {"uri": uri, "byteLength": 24})
    doc["bufferViews"][0]["byteLength"] = 24
    return json.dumps(doc).encode()


# Degenerate geometry (issue 37 §5): well-formed files that parse, then fail their job with a sentence a
# person understands (``job_error``), or succeed where the geometry is still a surface.

_BOX_OBJ = (b"v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1\n"
            b"f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\n"
            b"f 4 1 5\nf 4 5 8\n")


def obj_nan_vertex() -> bytes:
    """A box with one vertex at (nan, 1, 1)."""
    return _BOX_OBJ.replace(b"v -1 1 1\n", b"v nan 1 1\n")


def ply_inf_vertex() -> bytes:
    """A binary PLY triangle with an infinite coordinate."""
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
              b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    verts = np.array([[0, 0, 0], [np.inf, 0, 0], [0, 1, 0]], np.float32).tobytes()
    return header + verts + struct.pack("<B3i", 3, 0, 1, 2)


def obj_missing_vertex() -> bytes:
    """A box with a face naming vertex 99 of 8."""
    return _BOX_OBJ + b"f 1 2 99\n"


def off_missing_vertex() -> bytes:
    return b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n"


def glb_missing_vertex() -> bytes:
    """A GLB whose index buffer names vertex 7 of 3."""
    doc = _triangle_doc(3, {"byteLength": 48})
    doc["accessors"].append({"bufferView": 1, "componentType": 5125, "count": 3, "type": "SCALAR"})
    doc["bufferViews"].append({"buffer": 0, "byteOffset": 36, "byteLength": 12})
    doc["meshes"][0]["primitives"][0]["indices"] = 1
    return _glb(doc, _TRIANGLE + np.array([0, 1, 7], np.uint32).tobytes())


def obj_zero_area() -> bytes:
    """Faces that are all degenerate: collinear corners, a repeated corner, a point."""
    return b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\nf 2 2 2\n"


def obj_duplicate_faces() -> bytes:
    """A box whose every face is stored 50 times (the same winding): still a box."""
    head, _, faces = _BOX_OBJ.partition(b"f ")
    return head + (b"f " + faces) * 50


def obj_double_sided_plane() -> bytes:
    """A single square stored twice with opposite winding: no inside to find, still a surface."""
    return b"v -1 0 -1\nv 1 0 -1\nv 1 0 1\nv -1 0 1\nf 1 2 3\nf 1 3 4\nf 3 2 1\nf 4 3 1\n"


def ply_point_cloud() -> bytes:
    """A PLY with vertices only: a point cloud, which /v1/reconstruct takes and /v1/invert does not."""
    rows = np.random.default_rng(0).uniform(-1, 1, (64, 3))
    body = "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in rows).encode()
    return (b"ply\nformat ascii 1.0\nelement vertex 64\nproperty float x\nproperty float y\nproperty float z\n"
            b"end_header\n" + body)


def obj_point_cloud() -> bytes:
    """An OBJ of 'v' lines and no faces, as scanners and point-cloud exports write."""
    rows = np.random.default_rng(1).uniform(-1, 1, (40, 3))
    return "".join(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in rows).encode()


def off_point_cloud() -> bytes:
    """An OFF declaring vertices and 0 faces."""
    rows = np.random.default_rng(2).uniform(-1, 1, (20, 3))
    return b"OFF\n20 0 0\n" + "".join(f"{x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in rows).encode()


def glb_point_cloud() -> bytes:
    """A GLB whose only primitive has mode POINTS (0)."""
    doc = _triangle_doc(3, {"byteLength": 36})
    doc["meshes"][0]["primitives"][0]["mode"] = 0
    return _glb(doc, _TRIANGLE)


@dataclass(frozen=True)
class Hostile:
    name: str  # upload file name (never trusted: content is sniffed)
    make: Callable[[], bytes]
    status: int | None  # the HTTP answer at submission, or None: accepted (202)
    error_type: str | None = None  # expected error_type, where one is certain
    # accepted files: the job's error_type and a phrase of its message (None: the job succeeds), where certain
    job_error: tuple[str, str] | None = None


HOSTILE = [
    Hostile("accessor_bomb.glb", glb_accessor_bomb, 422, "invalid_mesh"),
    Hostile("instancing_bomb.glb", glb_instancing_bomb, 422, "mesh_too_large"),
    Hostile("ten_million_faces.glb", glb_ten_million_faces, 422, "mesh_too_large"),
    Hostile("node_cycle.glb", glb_node_cycle, 422, "invalid_mesh"),
    Hostile("deep_nesting.glb", glb_deep_nesting, 422, "invalid_mesh"),
    Hostile("external_buffer.gltf", gltf_external_buffer, 422, "invalid_mesh"),
    Hostile("deep_json.gltf", gltf_deep_json, 422, "invalid_mesh"),
    Hostile("short_data_uri.gltf", gltf_data_uri_lie, 422, "invalid_mesh"),
    Hostile("lying_header.ply", ply_lying_header, 422, "invalid_mesh"),
    Hostile("face_bomb.ply", ply_face_bomb, 422, "mesh_too_large"),
    Hostile("count_bomb.stl", stl_count_bomb, 415, "unsupported_media_type"),
    Hostile("lying_header.off", off_lying_header, 422, "invalid_mesh"),
    Hostile("face_bomb.obj", obj_face_bomb, 422, "mesh_too_large"),
    Hostile("chair.glb", zip_named_glb, 415, "unsupported_media_type"),
    Hostile("external_refs.obj", obj_external_references, None),  # parses; only its geometry is read
    Hostile("latin1.obj", obj_latin1, None),
    Hostile("triangle_soup.obj", obj_triangle_soup, None),
    Hostile("point_cloud.ply", ply_point_cloud, 422, "point_cloud"),
    Hostile("point_cloud.obj", obj_point_cloud, 422, "point_cloud"),
    Hostile("point_cloud.off", off_point_cloud, 422, "point_cloud"),
    Hostile("point_cloud.glb", glb_point_cloud, 422, "point_cloud"),
]
POINT_CLOUDS = HOSTILE[-4:]
DEGENERATE = [
    Hostile("nan_vertex.obj", obj_nan_vertex, None, job_error=("invalid_mesh", "1 of the mesh's 8 vertices has a NaN")),
    Hostile("inf_vertex.ply", ply_inf_vertex, None, job_error=("invalid_mesh", "NaN or infinite coordinate")),
    Hostile("missing_vertex.obj", obj_missing_vertex, None, job_error=("invalid_mesh", "refers to a vertex")),
    Hostile("missing_vertex.off", off_missing_vertex, None, job_error=("invalid_mesh", "refers to a vertex")),
    Hostile("missing_vertex.glb", glb_missing_vertex, None, job_error=("invalid_mesh", "refers to")),
    Hostile("zero_area.obj", obj_zero_area, None, job_error=("invalid_mesh", "zero surface area")),
    Hostile("duplicate_faces.obj", obj_duplicate_faces, None),
    Hostile("double_sided_plane.obj", obj_double_sided_plane, None),
]
HOSTILE += DEGENERATE
