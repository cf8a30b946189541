"""Cheap structural checks of an uploaded mesh file, before any parser allocates what its header claims.

A mesh parser trusts its header: a GLB accessor that claims 10⁹ vertices, a PLY or binary STL whose
counts exceed its bytes, or a scene that instances one mesh a thousand times make it allocate gigabytes
or run for minutes. These checks read only headers and the glTF JSON (pure Python, no dependencies), so
the API refuses such a file at submission, and the worker checks again before it parses. Every message
says what is wrong with the file and what is accepted.
"""

from __future__ import annotations

import json
import re
import struct
from typing import Any

from wavediff.client.errors import InvalidMesh, MeshTooLarge, PointCloudUpload
from wavediff.client.formats import describe_content, ply_header

DEFAULT_MAX_FACES = 2_000_000
MAX_SCENE_DEPTH = 64  # node nesting; real files stay in single digits
MAX_NODE_INSTANCES = 1_000_000  # nodes placed once the scene graph is walked (shared children count each time)
MAX_GLTF_JSON_BYTES = 64 * 2**20

FOR_POINTS = "send point clouds to /v1/reconstruct, which takes them"
ACCEPTED = ("accepted: OBJ, OFF, PLY, binary or ASCII STL, GLB, and glTF with its buffers embedded as "
            "data: URIs")

def point_cloud(points: int, where: str) -> PointCloudUpload:
    return PointCloudUpload(f"the file holds a point cloud ({points:,} points{where} and no faces), not a triangle "
                            f"mesh; {FOR_POINTS}")


def unrecognised_message(data: bytes, prefix: str = "") -> str:
    return f"{prefix}this is not a mesh file: it is {describe_content(data)}; {ACCEPTED}"


def check_mesh_file(data: bytes, file_type: str, max_faces: int = DEFAULT_MAX_FACES) -> None:
    """Raise :class:`InvalidMesh` when the file's structure is inconsistent, or :class:`MeshTooLarge`
    when it declares more than ``max_faces`` faces. Passing does not mean the file parses."""
    check = _CHECKS.get(file_type)
    if check is not None:
        check(data, max_faces)


def _too_many(what: str, n: int, max_faces: int, at_least: bool = False) -> MeshTooLarge:
    declares = f"declares at least {n:,}" if at_least else f"declares {n:,}"
    return MeshTooLarge(f"the file {declares} {what}, over the limit of {max_faces:,} faces; simplify the mesh "
                        "(e.g. a decimate modifier) and upload it again")


# --- binary STL -----------------------------------------------------------------------------------------


def _check_stl(data: bytes, max_faces: int) -> None:
    if data.lstrip()[:5].lower() == b"solid" and b"facet" in data[:4096]:
        n = data.count(b"facet normal")
        if n > max_faces:
            raise _too_many("triangles", n, max_faces)
        return
    if len(data) < 84:
        raise InvalidMesh(f"the binary STL is {len(data)} bytes, shorter than its 84-byte header")
    n = int.from_bytes(data[80:84], "little")
    if 84 + 50 * n != len(data):
        raise InvalidMesh(f"the file is binary but no mesh: read as a binary STL, its header declares {n:,} "
                          f"triangles ({84 + 50 * n:,} bytes) and the file is {len(data):,} bytes, so it is a "
                          f"damaged STL or another kind of file; {ACCEPTED}")
    if n > max_faces:
        raise _too_many("triangles", n, max_faces)


# --- PLY --------------------------------------------------------------------------------------------------

_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _check_ply(data: bytes, max_faces: int) -> None:
    try:
        header = ply_header(data)
    except ValueError as exc:
        raise InvalidMesh(str(exc)) from exc
    body, fmt = len(data) - header.body, header.format
    counts = {name: n for name, n, _ in header.elements}  # element name -> declared count
    rows = {name: sum(_row_bytes(p) for p in props) for name, _, props in header.elements}  # fewest bytes/row
    if counts.get("face", 0) > max_faces:
        raise _too_many("faces", counts["face"], max_faces)
    if counts.get("vertex", 0) and not counts.get("face", 0) and not counts.get("tristrips", 0):
        raise point_cloud(counts["vertex"], " in the PLY header")
    if fmt.startswith("binary"):
        need = sum(n * rows[k] for k, n in counts.items())
        if need > body:
            raise InvalidMesh(f"the PLY header declares {_counts_text(counts)}, which need at least {need:,} bytes, "
                              f"but the file holds {body:,}: it is truncated or its header is wrong")
    elif fmt == "ascii":
        total, lines = sum(counts.values()), data.count(b"\n", header.body - 1)
        if total > lines + 1:
            raise InvalidMesh(f"the PLY header declares {_counts_text(counts)} ({total:,} rows) but the file has "
                              f"{lines:,} lines after its header: it is truncated or its header is wrong")


def _row_bytes(prop: tuple[str, ...]) -> int:
    """Fewest bytes a binary row spends on one property: a list holds its count and at least one index."""
    if prop[0] == "list" and len(prop) >= 4:
        return _PLY_SIZES.get(prop[1], 1) + _PLY_SIZES.get(prop[2], 1)
    return _PLY_SIZES.get(prop[0], 1)


_PLURALS = {"vertex": "vertices", "face": "faces"}


def _counts_text(counts: dict[str, int]) -> str:
    return " and ".join(f"{n:,} {_PLURALS.get(name, name) if n != 1 else name}" for name, n in counts.items())


# --- OFF and OBJ ---------------------------------------------------------------------------------------------

_OFF_COUNTS = re.compile(rb"^\s*[CN]?OFF\s*(?:#[^\n]*\n|\s)*(\d+)\s+(\d+)")


def _check_off(data: bytes, max_faces: int) -> None:
    m = _OFF_COUNTS.match(data[:4096])
    if m is None:
        raise InvalidMesh("the OFF file has no vertex and face counts after its 'OFF' line")
    n_verts, n_faces = int(m.group(1)), int(m.group(2))
    if n_faces > max_faces:
        raise _too_many("faces", n_faces, max_faces)
    if n_verts and not n_faces:
        raise point_cloud(n_verts, " in the OFF header")
    lines = data.count(b"\n")
    if n_verts + n_faces > lines + 1:
        raise InvalidMesh(f"the OFF header declares {n_verts:,} vertices and {n_faces:,} faces but the file has "
                          f"{lines:,} lines: it is truncated or its header is wrong")


_OBJ_FACE = re.compile(rb"^[ \t]*f[ \t]", re.MULTILINE)
_OBJ_VERTEX = re.compile(rb"^[ \t]*v[ \t]", re.MULTILINE)


def _check_obj(data: bytes, max_faces: int) -> None:
    n = data.count(b"\nf ") + data.startswith(b"f ")
    if n > max_faces:
        raise _too_many("faces", n, max_faces)
    if not n and _OBJ_FACE.search(data) is None and _OBJ_VERTEX.search(data) is not None:
        raise point_cloud(len(_OBJ_VERTEX.findall(data)), " as 'v' lines")


# --- glTF / GLB ----------------------------------------------------------------------------------------------

_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _check_glb(data: bytes, max_faces: int) -> None:
    if len(data) < 20:
        raise InvalidMesh(f"the GLB file is {len(data)} bytes, shorter than its header")
    _, version, length = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise InvalidMesh(f"the GLB file is glTF version {version}; only glTF 2.0 is accepted")
    if length != len(data):
        raise InvalidMesh(f"the GLB header declares {length:,} bytes but the file is {len(data):,}: it is "
                          "truncated or padded")
    json_len, json_type = struct.unpack_from("<II", data, 12)
    if json_type != 0x4E4F534A or 20 + json_len > len(data):
        raise InvalidMesh("the GLB file's first chunk is not a complete JSON chunk")
    bin_len, offset = 0, 20 + json_len
    if offset + 8 <= len(data):
        bin_len, bin_type = struct.unpack_from("<II", data, offset)
        if bin_type != 0x004E4942 or offset + 8 + bin_len > len(data):
            raise InvalidMesh("the GLB file's binary chunk is cut short or mislabelled")
    _check_gltf_json(data[20:20 + json_len], max_faces, glb_bin=bin_len)


def _check_gltf(data: bytes, max_faces: int) -> None:
    _check_gltf_json(data, max_faces, glb_bin=None)


def _check_gltf_json(text: bytes, max_faces: int, glb_bin: int | None) -> None:
    if len(text) > MAX_GLTF_JSON_BYTES:
        raise InvalidMesh(f"the glTF JSON is over {MAX_GLTF_JSON_BYTES // 2**20} MB")
    try:
        doc = json.loads(text)
    except RecursionError:
        raise InvalidMesh("the glTF JSON is nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
        raise InvalidMesh(f"the glTF JSON is malformed ({exc})") from None
    if not isinstance(doc, dict):
        raise InvalidMesh("the glTF JSON is not an object")
    buffers = _buffer_sizes(doc, glb_bin)
    views = _objects(doc, "bufferViews")
    for i, view in enumerate(views):
        buf, size = view.get("buffer"), _int(view.get("byteLength"))
        if not isinstance(buf, int) or not 0 <= buf < len(buffers):
            raise InvalidMesh(f"glTF bufferView {i} names buffer {buf!r}, which does not exist")
        if _int(view.get("byteOffset", 0)) + size > buffers[buf]:
            raise InvalidMesh(f"glTF bufferView {i} reaches past the end of buffer {buf} ({buffers[buf]:,} bytes)")
    accessors = _objects(doc, "accessors")
    for i, acc in enumerate(accessors):
        count = _int(acc.get("count"))
        item = _COMPONENT_BYTES.get(acc.get("componentType", 5126), 4) * _TYPE_COMPONENTS.get(acc.get("type", ""), 1)
        view_index = acc.get("bufferView")
        if view_index is None:
            if count > 3 * max_faces:  # no data: a parser would allocate zeros for every element
                raise _too_many("elements in an accessor without data", count, 3 * max_faces)
            continue
        if not isinstance(view_index, int) or not 0 <= view_index < len(views):
            raise InvalidMesh(f"glTF accessor {i} names bufferView {view_index!r}, which does not exist")
        view = views[view_index]
        stride = _int(view.get("byteStride", 0)) or item
        need = _int(acc.get("byteOffset", 0)) + (stride * (count - 1) + item if count else 0)
        if need > _int(view.get("byteLength")):
            raise InvalidMesh(f"glTF accessor {i} declares {count:,} elements ({need:,} bytes), more than its "
                              f"bufferView holds ({_int(view.get('byteLength')):,} bytes)")
    faces, distinct = _instanced_faces(doc, accessors, max_faces)
    points = _point_primitives(doc, accessors)
    if points:
        raise point_cloud(points, " in POINTS primitives")
    if faces > max_faces:
        instanced = faces > distinct  # the walk stopped at the limit: there may be many more
        what = "triangles once its scene's instances are placed" if instanced else "triangles"
        raise _too_many(what, faces, max_faces, at_least=instanced)


def _buffer_sizes(doc: dict[str, Any], glb_bin: int | None) -> list[int]:
    sizes = []
    for i, buf in enumerate(_objects(doc, "buffers")):
        uri = buf.get("uri")
        if uri is None:
            if glb_bin is None or i != 0:
                raise InvalidMesh(f"glTF buffer {i} has no data: only a GLB's first buffer may omit its uri")
            sizes.append(min(_int(buf.get("byteLength")), glb_bin))
        elif isinstance(uri, str) and uri.startswith("data:"):
            sizes.append(len(uri) * 3 // 4)  # an upper bound on the decoded size
        else:
            raise InvalidMesh(f"glTF buffer {i} refers to the file {str(uri)[:100]!r}, which is not part of the "
                              "upload; embed it (export as GLB, or glTF with data: URIs)")
    return sizes


def _instanced_faces(doc: dict[str, Any], accessors: list[dict[str, Any]], max_faces: int) -> tuple[int, int]:
    """Triangles a loader makes: each mesh's triangles times the node instances that place it, walking
    the scene graph from its roots (cycles, too-deep nesting and too many instances are refused); the
    walk stops once the count is over ``max_faces``. Also returns the triangles of the meshes themselves."""
    meshes, nodes = _objects(doc, "meshes"), _objects(doc, "nodes")
    per_mesh = []
    for mesh in meshes:
        n = 0
        for prim in mesh.get("primitives", []) if isinstance(mesh.get("primitives"), list) else []:
            if not isinstance(prim, dict) or prim.get("mode", 4) != 4:
                continue
            ref = prim.get("indices", (prim.get("attributes") or {}).get("POSITION"))
            if isinstance(ref, int) and 0 <= ref < len(accessors):
                n += _int(accessors[ref].get("count")) // 3
        per_mesh.append(n)
    scenes = _objects(doc, "scenes")
    roots = [r for s in scenes for r in s.get("nodes", []) if isinstance(s.get("nodes"), list)]
    if not scenes:
        children = {c for n in nodes for c in n.get("children", []) if isinstance(n.get("children"), list)}
        roots = [i for i in range(len(nodes)) if i not in children]
    stack: list[tuple[Any, int, frozenset[int]]] = [(r, 1, frozenset()) for r in roots]
    total, visits = 0, 0
    while stack and total <= max_faces:
        index, depth, path = stack.pop()
        visits += 1
        if visits > MAX_NODE_INSTANCES:
            raise InvalidMesh(f"the glTF scene places over {MAX_NODE_INSTANCES:,} node instances")
        if not isinstance(index, int) or not 0 <= index < len(nodes):
            raise InvalidMesh(f"the glTF scene refers to node {index!r}, which does not exist")
        if index in path:
            raise InvalidMesh(f"the glTF scene graph has a cycle through node {index}")
        if depth > MAX_SCENE_DEPTH:
            raise InvalidMesh(f"the glTF scene graph is nested over {MAX_SCENE_DEPTH} levels deep")
        node = nodes[index]
        placed = node.get("mesh")
        if isinstance(placed, int) and 0 <= placed < len(per_mesh):
            total += per_mesh[placed]
        children = node.get("children", [])
        stack += [(c, depth + 1, path | {index}) for c in (children if isinstance(children, list) else [])]
    return total, sum(per_mesh)


def _point_primitives(doc: dict[str, Any], accessors: list[dict[str, Any]]) -> int:
    """Points held by primitives of mode POINTS (0), or 0 when any primitive has triangles (modes 4-6): a
    glTF point cloud is a file of points alone."""
    points = 0
    for mesh in _objects(doc, "meshes"):
        for prim in mesh.get("primitives", []) if isinstance(mesh.get("primitives"), list) else []:
            mode = prim.get("mode", 4) if isinstance(prim, dict) else None
            if mode in (4, 5, 6):
                return 0
            if mode == 0:
                ref = (prim.get("attributes") or {}).get("POSITION")
                if isinstance(ref, int) and 0 <= ref < len(accessors):
                    points += _int(accessors[ref].get("count"))
    return points


def _objects(doc: dict[str, Any], key: str) -> list[dict[str, Any]]:
    value = doc.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise InvalidMesh(f"the glTF JSON's {key!r} is not a list of objects")
    return value


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise InvalidMesh(f"the glTF JSON has {value!r} where a non-negative integer belongs")
    return value


_CHECKS = {"stl": _check_stl, "ply": _check_ply, "off": _check_off, "obj": _check_obj, "glb": _check_glb,
           "gltf": _check_gltf}
