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
