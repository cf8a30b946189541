"""Real files become one mesh in the right place, as a viewer shows them (issue 37 §4): glTF/GLB scenes with
nested node transforms (TRS and matrices), instancing, mirrored instances, several primitives, interleaved
buffers, two scenes and stray nodes; OBJ with objects, groups and a missing .mtl; PLY with extra properties
and elements; STL in ASCII (several solids) and binary. Every file is written here, byte by byte; the real
files of ../shared/meshes are checked where that folder exists.

A scene's rule (docs/service.md, "Uploads"): the whole default scene is one shape, every separate object in
its place; points and lines are not surfaces and are left out.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

trimesh = pytest.importorskip("trimesh")
mesh_io = pytest.importorskip("wavediff.models.representation.mesh_io")

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


# --- a glTF scene, written by hand, with its triangles computed here --------------------------------


def glb(doc: dict[str, Any], blob: bytes) -> bytes:
    """A GLB container: the JSON chunk and the BIN chunk, each padded to 4 bytes."""
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def trs(translation: Any = (0, 0, 0), rotation: Any = (0, 0, 0, 1), scale: Any = (1, 1, 1)) -> np.ndarray:
    """glTF's local matrix T · R · S (rotation a unit quaternion x, y, z, w)."""
    x, y, z, w = rotation
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    out = np.eye(4)
    out[:3, :3] = r * np.asarray(scale, dtype=np.float64)
    out[:3, 3] = translation
    return out


class SceneWriter:
    """Accessors over one buffer; ``triangles`` collects what a viewer draws, in world coordinates."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def _view(self, data: bytes, stride: int | None = None) -> int:
        self.blob += b"\0" * (-len(self.blob) % 4)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if stride:
            view["byteStride"] = stride
        self.blob += data
        self.views.append(view)
        return len(self.views) - 1

    def positions(self, verts: np.ndarray, interleave_normals: bool = False) -> int:
        verts = np.asarray(verts, dtype="<f4")
        if interleave_normals:  # POSITION and NORMAL in one view, 24-byte stride, as many exporters write
            data = np.concatenate([verts, np.zeros_like(verts)], axis=1).tobytes()
            view = self._view(data, stride=24)
        else:
            view = self._view(verts.tobytes())
        self.accessors.append({"bufferView": view, "componentType": 5126, "count": len(verts), "type": "VEC3",
                               "min": verts.min(axis=0).tolist(), "max": verts.max(axis=0).tolist()})
        return len(self.accessors) - 1

    def indices(self, faces: np.ndarray, dtype: str = "<u4") -> int:
        view = self._view(np.asarray(faces, dtype=dtype).ravel().tobytes())
        self.accessors.append({"bufferView": view, "componentType": {"<u2": 5123, "<u4": 5125}[dtype],
                               "count": int(np.asarray(faces).size), "type": "SCALAR"})
        return len(self.accessors) - 1


def tetra() -> tuple[np.ndarray, np.ndarray]:
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    return verts, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # outward


def scene_file() -> tuple[dict[str, Any], bytes, np.ndarray]:
    """A scene that exercises what real exporters write; returns (glTF JSON, buffer, expected triangles).

    mesh 0 has two primitives (a box with uint16 indices over an interleaved buffer, and a tetrahedron);
    mesh 1 is a point primitive. The default scene (1 of 2) holds: a parent (translated, rotated 90° about
    y, scaled 2) with an instance of mesh 0 at a local offset and another through a column-major matrix; a
    mirrored instance (scale -1 on x, whose winding a viewer reverses); and the point mesh. Scene 0 and a
    node in no scene hold far-away boxes that a viewer never draws."""
    box = trimesh.creation.box(extents=(1.0, 0.5, 0.25))
    tet_v, tet_f = tetra()
    w = SceneWriter()
    box_pos, box_idx = w.positions(box.vertices, interleave_normals=True), w.indices(box.faces, "<u2")
    tet_pos, tet_idx = w.positions(tet_v), w.indices(tet_f)
    cloud = w.positions(np.random.default_rng(0).uniform(-50, 50, (20, 3)))
    half = np.sqrt(0.5)
    matrix = trs(translation=(0, 0, -3), scale=(1, 3, 1))
    nodes: list[dict[str, Any]] = [
        {"children": [1, 2], "translation": [10, 0, 0], "rotation": [0, half, 0, half], "scale": [2, 2, 2]},
        {"mesh": 0, "translation": [0, 1, 0]},
        {"mesh": 0, "matrix": matrix.T.ravel().tolist()},  # glTF matrices are column-major
        {"mesh": 0, "translation": [-4, 0, 0], "scale": [-1, 1, 1]},
        {"mesh": 1},
        {"mesh": 0, "translation": [500, 0, 0]},  # in scene 0 only
        {"mesh": 0, "translation": [-500, 0, 0]},  # in no scene
    ]
    doc = {"asset": {"version": "2.0"}, "scene": 1, "scenes": [{"nodes": [5]}, {"nodes": [0, 3, 4]}],
           "nodes": nodes, "meshes": [
               {"primitives": [{"attributes": {"POSITION": box_pos}, "indices": box_idx},
                               {"attributes": {"POSITION": tet_pos}, "indices": tet_idx}]},
               {"primitives": [{"attributes": {"POSITION": cloud}, "mode": 0}]}],
           "accessors": w.accessors, "bufferViews": w.views, "buffers": [{"byteLength": len(w.blob)}]}
    parent = trs((10, 0, 0), (0, half, 0, half), (2, 2, 2))
    placements = [parent @ trs((0, 1, 0)), parent @ matrix, trs((-4, 0, 0), scale=(-1, 1, 1))]
    triangles = []
    for world in placements:
        for verts, faces in ((box.vertices, box.faces), (tet_v, tet_f)):
            tri = (np.c_[verts, np.ones(len(verts))] @ world.T)[:, :3][faces]
            triangles.append(tri[:, ::-1] if np.linalg.det(world[:3, :3]) < 0 else tri)
    return doc, bytes(w.blob), np.concatenate(triangles)


def canonical(triangles: np.ndarray, decimals: int = 5) -> np.ndarray:
    """Triangles as a sorted set, each rolled to start at its smallest corner: equal sets of equally wound
    triangles compare equal, whatever the vertex order or indexing."""
    tri = np.round(np.asarray(triangles, dtype=np.float64), decimals) + 0.0
    rolled = []
    for t in tri:
        first = min(range(3), key=lambda k: tuple(t[k]))
        rolled.append(np.roll(t, -first, axis=0).ravel())
    out = np.array(rolled)
    return out[np.lexsort(out.T[::-1])]


def test_a_gltf_scene_becomes_one_mesh_as_a_viewer_draws_it() -> None:
    doc, blob, expected = scene_file()
    mesh = mesh_io.load_mesh(glb(doc, blob))
    assert len(mesh.faces) == len(expected) == 3 * (12 + 4)  # three instances, two primitives each, no points
    np.testing.assert_allclose(canonical(mesh.vertices[mesh.faces]), canonical(expected), atol=2e-5)
    lo, hi = mesh.bounds
    assert hi[0] < 100 and lo[0] > -100  # nothing from scene 0, the stray node or the far-flung points


def test_a_gltf_with_an_embedded_buffer_is_the_same_scene() -> None:
    doc, blob, expected = scene_file()
    doc["buffers"] = [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64,"
                                                      + base64.b64encode(blob).decode()}]
    mesh = mesh_io.load_mesh(json.dumps(doc).encode())
    np.testing.assert_allclose(canonical(mesh.vertices[mesh.faces]), canonical(expected), atol=2e-5)


def test_a_mirrored_instance_stays_a_solid() -> None:
    """A viewer reverses the winding under a negative determinant; so does the loader, so the TSDF's inside
    (a winding number) is the inside of every instance."""
    doc, blob, _ = scene_file()
    doc["scenes"][1]["nodes"] = [3]
    mesh = mesh_io.load_mesh(glb(doc, blob))
    assert mesh.volume == pytest.approx(1.0 * 0.5 * 0.25 + 1 / 6, rel=1e-5)  # positive: outward faces


def test_several_separate_objects_are_kept_whole_and_in_place() -> None:
    """The rule for scenes of separate objects: the whole scene is the shape (the model sees what the viewer
    shows; a user who wants one object exports it alone)."""
    w = SceneWriter()
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    pos, idx = w.positions(box.vertices), w.indices(box.faces)
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1]}],
           "nodes": [{"mesh": 0, "translation": [-3, 0, 0]}, {"mesh": 0, "translation": [3, 0, 0], "scale": [2, 2, 2]}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": pos}, "indices": idx}]}],
           "accessors": w.accessors, "bufferViews": w.views, "buffers": [{"byteLength": len(w.blob)}]}
    mesh = mesh_io.load_mesh(glb(doc, bytes(w.blob)))
    np.testing.assert_allclose(mesh.bounds, [[-3.5, -1.0, -1.0], [4.0, 1.0, 1.0]])
    assert len(mesh.split(only_watertight=False)) == 2 and len(mesh.faces) == 24
    normalised = mesh_io.normalize_mesh(mesh)
    np.testing.assert_allclose(normalised.bounds[:, 0], [-0.9, 0.9])  # both objects span the frame together


OBJ = """# two objects, three groups, two materials, and a material library that is not there
mtllib missing.mtl
o seat
g top
v 0 0 0
v 1 0 0
v 0 1 0
v 0 0 1
usemtl wood
f 1 3 2
f 1 2 4
g under
usemtl metal
f 1 4 3
f 2 3 4
o legs
g left
v 5 5 5
v 6 5 5
v 5 6 5
v 5 5 6
f -4 -2 -3
f 5/1 6/1 8/1
f 5//1 8//1 7//1
f 6 7 8
"""


def test_obj_objects_groups_and_a_missing_mtl(tmp_path: Path) -> None:
    tet_v, tet_f = tetra()
    expected = np.concatenate([tet_v[tet_f], (tet_v + 5)[tet_f]])
    (tmp_path / "chair.obj").write_text(OBJ)  # no missing.mtl beside it
    for source in (OBJ.encode(), tmp_path / "chair.obj"):
        mesh = mesh_io.load_mesh(source)
        np.testing.assert_allclose(canonical(mesh.vertices[mesh.faces]), canonical(expected), atol=1e-9)


def _tetra_ply(binary: bool) -> bytes:
    """A PLY with only vertices and faces as geometry, plus extra properties (vertex quality and colour, a
    per-face flag before the index list) and an extra element (edges) after the faces."""
    verts, faces = tetra()
    fmt = "binary_little_endian" if binary else "ascii"
    head = (f"ply\nformat {fmt} 1.0\ncomment written by a scanner\nelement vertex 4\nproperty double x\n"
            "property double y\nproperty double z\nproperty float quality\nproperty uchar red\n"
            "element face 4\nproperty uchar flags\nproperty list uchar uint vertex_indices\n"
            "element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n").encode()
    if binary:
        body = b"".join(struct.pack("<dddfB", *v, 0.5, 200) for v in verts)
        body += b"".join(struct.pack("<BB3I", 7, 3, *f) for f in faces) + struct.pack("<ii", 0, 1)
    else:
        body = "".join(f"{x} {y} {z} 0.5 200\n" for x, y, z in verts).encode()
        body += "".join(f"7 3 {a} {b} {c}\n" for a, b, c in faces).encode() + b"0 1\n"
    return head + body


@pytest.mark.parametrize("binary", [False, True])
def test_ply_with_extra_properties_and_elements(binary: bool) -> None:
    verts, faces = tetra()
    mesh = mesh_io.load_mesh(_tetra_ply(binary))
    np.testing.assert_allclose(canonical(mesh.vertices[mesh.faces]), canonical(verts[faces]), atol=1e-12)


def _ascii_stl(solids: dict[str, np.ndarray]) -> bytes:
    out = []
    for name, tris in solids.items():
        out.append(f"solid {name}")
        for t in tris:
            corners = [f"      vertex {x:.9e} {y:.9e} {z:.9e}" for x, y, z in t]
            out += ["  facet normal 0 0 0", "    outer loop", *corners, "    endloop", "  endfacet"]
        out.append(f"endsolid {name}")
    return ("\r\n".join(out) + "\r\n").encode()  # Windows line endings, as many CAD tools write


def _binary_stl(tris: np.ndarray, header: bytes) -> bytes:
    body = b"".join(struct.pack("<12fH", 0, 0, 0, *t.ravel(), 0) for t in np.asarray(tris, dtype=np.float64))
    return header.ljust(80, b" ") + struct.pack("<I", len(tris)) + body


def test_stl_ascii_with_several_solids_and_binary() -> None:
    tet_v, tet_f = tetra()
    first, second = tet_v[tet_f], (tet_v * 2 + (10, 0, 0))[tet_f]
    both = np.concatenate([first, second])
    ascii_mesh = mesh_io.load_mesh(_ascii_stl({"seat": first, "legs": second}))
    np.testing.assert_allclose(canonical(ascii_mesh.vertices[ascii_mesh.faces]), canonical(both), atol=1e-9)
    for header in (b"binary STL from a slicer", b"solid but binary, as some exporters name it"):
        mesh = mesh_io.load_mesh(_binary_stl(both, header))
        np.testing.assert_allclose(canonical(mesh.vertices[mesh.faces]), canonical(both), atol=1e-6)


# --- the real files of ../shared ---------------------------------------------------------------------


def shared(relative: str) -> Path:
    path = SHARED / relative
    if not path.is_file():
        pytest.skip(f"{relative} is not in ../shared/meshes (read ../shared/README.md)")
    return path


@pytest.mark.parametrize(("name", "faces"), [
    ("awkward/trimesh_two_objects.obj", 16),  # two objects: both kept
    ("awkward/tinyobj_missing_material_file.obj", 36),  # quads (triangulated) and a .mtl that is not there
    ("awkward/trimesh_multibody.stl", 32),  # several solids in one ASCII STL
    ("awkward/trimesh_metadata.ply", 2),
])
def test_real_files_load_whole(name: str, faces: int) -> None:
    path = shared(name)
    from_bytes, from_path = mesh_io.load_mesh(path.read_bytes()), mesh_io.load_mesh(path)
    assert len(from_bytes.faces) == len(from_path.faces) == faces
    np.testing.assert_allclose(from_bytes.bounds, from_path.bounds)


def test_the_same_box_in_ascii_and_binary_stl() -> None:
    a = mesh_io.load_mesh(shared("awkward/gc_stl_box_ascii.stl").read_bytes())
    b = mesh_io.load_mesh(shared("awkward/gc_stl_box_binary.stl").read_bytes())
    np.testing.assert_allclose(canonical(a.vertices[a.faces]), canonical(b.vertices[b.faces]), atol=1e-4)


def _world_triangles(path: Path) -> np.ndarray:
    """A GLB's triangles placed by its node graph, read with this file's own code (no trimesh loader)."""
    raw = path.read_bytes()
    length = struct.unpack_from("<I", raw, 12)[0]
    doc = json.loads(raw[20:20 + length])
    blob = raw[20 + length + 8:]
    sizes = {"SCALAR": 1, "VEC3": 3}
    dtypes = {5121: "<u1", 5123: "<u2", 5125: "<u4", 5126: "<f4"}

    def read(index: int) -> np.ndarray:
        acc = doc["accessors"][index]
        view = doc["bufferViews"][acc["bufferView"]]
        width, dtype = sizes[acc["type"]], np.dtype(dtypes[acc["componentType"]])
        stride = view.get("byteStride") or width * dtype.itemsize
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        rows = [np.frombuffer(blob, dtype, width, start + i * stride) for i in range(acc["count"])]
        return np.array(rows)

    def local(node: dict[str, Any]) -> np.ndarray:
        if "matrix" in node:
            return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
        return trs(node.get("translation", (0, 0, 0)), node.get("rotation", (0, 0, 0, 1)), node.get("scale", (1, 1, 1)))

    out: list[np.ndarray] = []

    def walk(index: int, parent: np.ndarray) -> None:
        node = doc["nodes"][index]
        world = parent @ local(node)
        for prim in doc["meshes"][node["mesh"]]["primitives"] if "mesh" in node else []:
            if prim.get("mode", 4) != 4:
                continue
            verts = read(prim["attributes"]["POSITION"]).astype(np.float64)
            faces = read(prim["indices"]).reshape(-1, 3) if "indices" in prim else np.arange(len(verts)).reshape(-1, 3)
            tri = (np.c_[verts, np.ones(len(verts))] @ world.T)[:, :3][faces]
            out.append(tri[:, ::-1] if np.linalg.det(world[:3, :3]) < 0 else tri)
        for child in node.get("children", []):
            walk(child, world)

    for root in doc["scenes"][doc.get("scene", 0)]["nodes"]:
        walk(root, np.eye(4))
    return np.concatenate(out)


def test_real_furniture_with_node_transforms_lands_where_its_graph_puts_it() -> None:
    """Every shared furniture GLB whose nodes carry transforms (a handful are checked): the loaded mesh is
    the file's node graph, placed and wound as glTF says."""
    folder = SHARED / "furniture"
    if not folder.is_dir():
        pytest.skip("../shared/meshes/furniture is absent (read ../shared/README.md)")
    checked = 0
    for path in sorted(folder.glob("*.glb")):
        raw = path.read_bytes()
        doc = json.loads(raw[20:20 + struct.unpack_from("<I", raw, 12)[0]])
        moved = [n for n in doc.get("nodes", []) if set(n) & {"matrix", "translation", "rotation", "scale"}]
        packed = set(doc.get("extensionsUsed", [])) & {"KHR_draco_mesh_compression", "EXT_meshopt_compression",
                                                       "KHR_mesh_quantization"}  # geometry this reader can't read
        if not moved or packed or len(doc.get("nodes", [])) < 2:
            continue
        mesh = mesh_io.load_mesh(raw)
        expected = _world_triangles(path)
        scale = float(np.ptp(expected.reshape(-1, 3), axis=0).max())
        np.testing.assert_allclose(canonical(mesh.vertices[mesh.faces] / scale, 4),
                                   canonical(expected / scale, 4), atol=2e-4, err_msg=path.name)
        checked += 1
        if checked == 5:
            break
    if not checked:
        pytest.skip("no multi-node furniture GLB with node transforms in ../shared")
