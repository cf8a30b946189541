"""Mesh file formats accepted on the wire, and content sniffing (pure Python, no dependencies).

Lives in the contract package so that the API (which must not import the numerical core) and the
worker agree on what an upload is, from its bytes rather than its file name.
"""

from __future__ import annotations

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


def sniff_format(data: bytes) -> str | None:
    """Guess a mesh file type from its content; ``None`` if it is none of :data:`UPLOAD_FORMATS`."""
    head = data[:512]
    if head[:4] == b"glTF":
        return "glb"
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
