"""Mesh file formats accepted on the wire, and content sniffing (pure Python, no dependencies).

Lives in the contract package so that the API (which must not import the numerical core) and the
worker agree on what an upload is, from its bytes rather than its file name.
"""

from __future__ import annotations

from dataclasses import dataclass

UPLOAD_FORMATS = ("glb", "gltf", "obj", "off", "ply", "stl")
EXPORT_FORMATS = ("glb", "obj", "ply", "stl", "off")
MIME_TYPES = {
    "glb": "model/gltf-binary",
    "obj": "model/obj",
    "ply": "application/x-ply",
    "stl": "model/stl",
    "off": "text/plain",
}
_OBJ_KEYWORDS = {"v", "f", "vn", "vt", "o", "g", "mtllib", "usemtl", "s", "l", "p"}
_MAGIC = (  # what an upload that is no mesh usually is, for a message that names it
    (b"PK\x03\x04", "a zip archive"), (b"\x1f\x8b", "a gzip file"), (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"), (b"%PDF", "a PDF document"), (b"Rar!", "a RAR archive"),
    (b"7z\xbc\xaf", "a 7-Zip archive"), (b"\x7fELF", "an executable"), (b"BLENDER", "a .blend file"),
    (b"Kaydara FBX", "an FBX file"),
)


def describe_content(data: bytes) -> str:
    """What an unrecognised upload looks like, e.g. "a zip archive", for a 415 message."""
    for magic, what in _MAGIC:
        if data.startswith(magic):
            return what
    if not data:
        return "empty"
    if b"\0" not in data[:4096]:
        return "text in no mesh format"
    if len(data) >= 84:  # what a binary STL whose header lies looks like
        n = int.from_bytes(data[80:84], "little")
        return (f"binary data of no mesh format (read as a binary STL, its header declares {n:,} triangles, "
                f"{84 + 50 * n:,} bytes, where the file has {len(data):,})")
    return "binary data of no mesh format"



def sniff_format(data: bytes) -> str | None:
    """Guess a mesh file type from its content; ``None`` if it is none of :data:`UPLOAD_FORMATS`."""
    head = data[:512]
    if head[:4] == b"glTF":
        return "glb"
    if any(head.startswith(magic) for magic, _ in _MAGIC):  # an archive of a mesh is not a mesh
        return None
    stripped = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if stripped[:3] == b"ply":
        return "ply"
    if stripped[:3] == b"OFF" or stripped[:4] in (b"COFF", b"NOFF"):
        return "off"
    if stripped[:1] == b"{" and b'"asset"' in data[:65536]:
        return "gltf"
    if stripped[:5].lower() == b"solid" and b"facet" in data[:4096]:
        return "stl"
    if len(data) >= 84:
        n_tri = int.from_bytes(data[80:84], "little")
        if n_tri > 0 and 84 + 50 * n_tri == len(data):
            return "stl"
    text = head.decode("latin-1")
    for line in text.splitlines():
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if tokens[0] in _OBJ_KEYWORDS:
            return "obj"
    return None


PLY_HEADER_LIMIT = 1 << 16  # a PLY header longer than this is refused, before any parser reads the body


@dataclass(frozen=True)
class PlyHeader:
    """A PLY header as declared: format, elements in order with their counts and properties, and where the
    body starts. Each property is the tokens after ``property``: ``("float", "x")`` or
    ``("list", "uchar", "int", "vertex_indices")``."""

    format: str
    elements: list[tuple[str, int, list[tuple[str, ...]]]]
    body: int

    def count(self, element: str) -> int:
        return next((n for name, n, _ in self.elements if name == element), 0)


def ply_header(data: bytes) -> PlyHeader:
    """Read a PLY header (the mesh check and the point-cloud reader share it); ValueError, with a message for
    users, when it has no ``end_header`` within :data:`PLY_HEADER_LIMIT` bytes or a count is not a number."""
    end = data.find(b"end_header", 0, PLY_HEADER_LIMIT)
    if end < 0:
        raise ValueError("the PLY file has no 'end_header' line in its first 64 KB")
    newline = data.find(b"\n", end)
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    for line in data[:end].decode("latin-1").split("\n"):
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == "format" and len(tokens) > 1:
            fmt = tokens[1]
        elif tokens[0] == "element" and len(tokens) == 3:
            if not tokens[2].isdigit():
                raise ValueError(f"the PLY header's element count {tokens[2]!r} is not a number")
            elements.append((tokens[1], int(tokens[2]), []))
        elif tokens[0] == "property" and elements and len(tokens) >= 3:
            elements[-1][2].append(tuple(tokens[1:]))
    return PlyHeader(fmt, elements, len(data) if newline < 0 else newline + 1)
