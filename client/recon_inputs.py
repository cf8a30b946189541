"""Reconstruction uploads, read and checked from their bytes in pure Python: a point cloud or one image.

The API process imports no numpy, yet a bad upload must be a 4xx at submission, so the point parsers live
here and the worker reuses them (it turns the floats into an array). Formats:
- point clouds: PLY with vertices only (ASCII or binary; a PLY with faces is a mesh, for ``/v1/invert``),
  ``.xyz`` (``x y z`` per line, extra columns ignored), ``.pts`` (the same, optionally after a line with
  the point count), ``.npy`` (an (N, 3) float16/32/64 array);
- images: PNG or JPEG, whose size is read from the header (decoding happens in the worker).
"""

from __future__ import annotations

import ast
import math
import struct
import sys
from array import array
from dataclasses import dataclass

from wavediff.client.errors import ImageTooLarge, InvalidInput, UnsupportedMediaType
from wavediff.client.formats import describe_content, ply_header, sniff_format

POINT_FORMATS = ("ply", "xyz", "pts", "npy")
IMAGE_FORMATS = ("png", "jpeg")
MIN_POINTS = 256
MAX_POINTS = 1_000_000
MIN_IMAGE_SIDE = 32
MAX_IMAGE_SIDE = 4096
MAX_IMAGE_PIXELS = 4096 * 4096
ACCEPTED = ("a point cloud (PLY with vertices only, .xyz, .pts, or .npy of shape (N, 3)) or an image (PNG, JPEG)")

_PLY_TYPES = {"char": "b", "int8": "b", "uchar": "B", "uint8": "B", "short": "h", "int16": "h", "ushort": "H",
              "uint16": "H", "int": "i", "int32": "i", "uint": "I", "uint32": "I", "float": "f", "float32": "f",
              "double": "d", "float64": "d"}
_NPY_FLOATS = {"f2": "e", "f4": "f", "f8": "d"}


@dataclass(frozen=True)
class ReconUpload:
    """What an upload is: ``kind`` 'points' (with ``count``) or 'image' (with ``width``, ``height``)."""

    kind: str
    file_type: str
    count: int = 0
    width: int = 0
    height: int = 0


def sniff_recon(data: bytes) -> str | None:
    """The upload's format (one of :data:`POINT_FORMATS` + :data:`IMAGE_FORMATS`), or None."""
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if data.startswith(b"\xff\xd8\xff"):
        return "jpeg"
    if data.startswith(b"\x93NUMPY"):
        return "npy"
    if data.lstrip(b"\xef\xbb\xbf \t\r\n")[:4] in (b"ply\n", b"ply\r"):
        return "ply"
    lines = [ln for ln in _text_lines(data[:4096])[:-1] if ln and not ln.startswith("#")]  # last may be cut
    if len(lines) >= 2 and _is_count(lines[0]) and _floats(lines[1]) is not None:
        return "pts"
    if lines and _floats(lines[0]) is not None:
        return "xyz"
    return None


def check_recon_upload(data: bytes) -> ReconUpload:
    """Sniff and validate an upload: 415 for what is neither kind, 422 (``invalid_input`` /
    ``image_too_large``) for a point cloud or image that cannot be used. Reads every point (seconds for
    a million), so callers run it off the event loop."""
    file_type = sniff_recon(data)
    if file_type is None:
        mesh = sniff_format(data)
        if mesh is not None:
            raise UnsupportedMediaType(f"the upload is a mesh ({mesh.upper()}): send meshes to /v1/invert, and here "
                                       f"{ACCEPTED}")
        what = describe_content(data)
        what = "text in no point-cloud format" if what.startswith("text") else what
        raise UnsupportedMediaType(f"the upload is {what}; send {ACCEPTED}")
    if file_type in IMAGE_FORMATS:
        width, height = image_size(data, file_type)
        return ReconUpload("image", file_type, width=width, height=height)
    return ReconUpload("points", file_type, count=len(read_points(data, file_type)) // 3)


def read_points(data: bytes, file_type: str) -> array:
    """Flat ``array('d')`` of x, y, z per point, validated: count within [MIN_POINTS, MAX_POINTS], every
    coordinate finite, not all points equal."""
    readers = {"ply": _read_ply, "npy": _read_npy, "xyz": _read_text, "pts": _read_text}
    if file_type not in readers:
        raise UnsupportedMediaType(f"{file_type!r} is no point-cloud format; send {ACCEPTED}")
    values = readers[file_type](data)
    n = len(values) // 3
    if n < MIN_POINTS:
        raise InvalidInput(f"the point cloud has {n} points; at least {MIN_POINTS} are needed")
    if n > MAX_POINTS:
        raise InvalidInput(f"the point cloud has {n:,} points; at most {MAX_POINTS:,} are accepted")
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise InvalidInput(f"point {i // 3} has a NaN or infinite coordinate; every coordinate must be finite")
    if all(max(values[a::3]) == min(values[a::3]) for a in range(3)):
        raise InvalidInput("the points all coincide")
    return values


def image_size(data: bytes, file_type: str) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR or a JPEG's frame header, within the accepted limits."""
    if file_type == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise InvalidInput("the PNG is truncated or has no IHDR header")
        width, height = struct.unpack(">II", data[16:24])
    else:
        width, height = _jpeg_size(data)
    if min(width, height) < MIN_IMAGE_SIDE:
        raise InvalidInput(f"the image is {width}×{height}; each side needs at least {MIN_IMAGE_SIDE} pixels")
    if max(width, height) > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
        raise ImageTooLarge(f"the image is {width}×{height}; at most {MAX_IMAGE_SIDE}×{MAX_IMAGE_SIDE} is accepted")
    return width, height


# --- formats -----------------------------------------------------------------------------------------


def _text_lines(data: bytes) -> list[str]:
    return [ln.strip() for ln in data.decode("latin-1").splitlines()]


def _is_count(line: str) -> bool:
    return line.isdigit()


def _floats(line: str) -> list[float] | None:
    tokens = line.replace(",", " ").split()
    if len(tokens) < 3:
        return None
    try:
        return [float(t) for t in tokens[:3]]
    except ValueError:
        return None


def _read_text(data: bytes) -> array:
    if len(data) > 64 * (MAX_POINTS + 1):
        raise InvalidInput(f"the point file is too long for {MAX_POINTS:,} points")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidInput(f"the point file is not text (byte {exc.start} is not UTF-8)") from exc
    out = array("d")
    lines = [ln.strip() for ln in text.splitlines()]
    body = [(k, ln) for k, ln in enumerate(lines, 1) if ln and not ln.startswith("#")]
    if body and _is_count(body[0][1]):
        body = body[1:]
    for number, line in body:
        xyz = _floats(line)
        if xyz is None:
            raise InvalidInput(f"line {number} is not 'x y z': {line[:60]!r}")
        out.extend(xyz)
    return out


def _read_npy(data: bytes) -> array:
    major = data[6] if len(data) > 6 else 0
    size_bytes = 2 if major == 1 else 4
    if len(data) < 8 + size_bytes or major not in (1, 2, 3):
        raise InvalidInput("the .npy file is truncated")
    header_len = int.from_bytes(data[8:8 + size_bytes], "little")
    start = 8 + size_bytes + header_len
    try:
        header = ast.literal_eval(data[8 + size_bytes:start].decode("latin-1"))
        descr, fortran, shape = str(header["descr"]), bool(header["fortran_order"]), tuple(header["shape"])
    except (ValueError, SyntaxError, KeyError, TypeError) as exc:
        raise InvalidInput("the .npy header cannot be read") from exc
    if len(shape) != 2 or shape[1] != 3:
        raise InvalidInput(f"the .npy array has shape {shape}; a point cloud is (N, 3)")
    order, kind = descr[:1], descr[1:]
    if kind not in _NPY_FLOATS or order not in "<>|=":
        raise InvalidInput(f"the .npy array holds {descr!r}; send float16, float32 or float64 coordinates")
    if shape[0] > MAX_POINTS:
        raise InvalidInput(f"the point cloud has {shape[0]:,} points; at most {MAX_POINTS:,} are accepted")
    code = _NPY_FLOATS[kind]
    body = data[start:]
    need = shape[0] * 3 * struct.calcsize(code)
    if len(body) < need:
        raise InvalidInput(f"the .npy file declares {shape[0]:,} points but holds {len(body):,} of {need:,} bytes")
    if code == "e":
        flat = array("d", (v for (v,) in struct.iter_unpack((">" if order == ">" else "<") + code, body[:need])))
    else:
        raw = array(code)
        raw.frombytes(body[:need])
        if order in "<>" and (order == ">") != (sys.byteorder == "big"):
            raw.byteswap()
        flat = array("d", raw)
    if fortran:  # column-major: all x, then all y, then all z
        n = shape[0]
        flat = array("d", (flat[a * n + i] for i in range(n) for a in range(3)))
    return flat


def _read_ply(data: bytes) -> array:
    try:
        header = ply_header(data)
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc
    fmt, offset = header.format, header.body
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InvalidInput(f"the PLY format {fmt!r} is not ascii, binary_little_endian or binary_big_endian")
    if header.count("face") > 0:
        raise InvalidInput(f"the PLY has {header.count('face'):,} faces: it is a mesh; send meshes to /v1/invert, "
                           "or a PLY with vertices only here")
    if not header.elements or header.elements[0][0] != "vertex":
        raise InvalidInput("the PLY has no vertex element first")
    _, n, props = header.elements[0]
    names = [p[-1] for p in props]
    if not {"x", "y", "z"} <= set(names):
        raise InvalidInput("the PLY's vertices have no x, y and z properties")
    if n > MAX_POINTS:
        raise InvalidInput(f"the point cloud has {n:,} points; at most {MAX_POINTS:,} are accepted")
    where = [names.index(a) for a in "xyz"]
    if fmt == "ascii":
        lines = [ln for ln in data[offset:].decode("latin-1").split("\n", n)[:n] if ln.strip()]
        if len(lines) < n:
            raise InvalidInput(f"the PLY declares {n:,} vertices but holds {len(lines):,}")
        out = array("d")
        for k, line in enumerate(lines):
            tokens = line.split()
            try:
                out.extend(float(tokens[i]) for i in where)
            except (IndexError, ValueError) as exc:
                raise InvalidInput(f"vertex {k} of the ASCII PLY is not a row of {len(names)} numbers") from exc
        return out
    if any(p[0] == "list" or p[0] not in _PLY_TYPES for p in props):
        raise InvalidInput("the PLY's vertex element has a list or unknown property type")
    row = ("<" if fmt == "binary_little_endian" else ">") + "".join(_PLY_TYPES[p[0]] for p in props)
    size = struct.calcsize(row)
    if len(data) - offset < n * size:
        raise InvalidInput(f"the PLY declares {n:,} vertices of {size} bytes but holds {len(data) - offset:,} bytes")
    out = array("d")
    for values in struct.iter_unpack(row, data[offset:offset + n * size]):
        out.extend(float(values[i]) for i in where)
    return out


def _jpeg_size(data: bytes) -> tuple[int, int]:
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise InvalidInput("the JPEG is malformed (no marker where one is expected)")
        marker = data[pos + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2:pos + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if pos + 9 > len(data):
                break
            height, width = struct.unpack(">HH", data[pos + 5:pos + 9])
            return width, height
        if marker == 0xD9 or length < 2:
            break
        pos += 2 + length
    raise InvalidInput("the JPEG is truncated: no frame header with its size")
