"""Reconstruction uploads: the pure-Python point and image readers of the contract package, against numpy and
Pillow, and the inputs as the encoders see them."""

from __future__ import annotations

import io
import re
import struct

import numpy as np
import pytest
from PIL import Image

from wavediff.client.errors import ImageTooLarge, InvalidInput, UnsupportedMediaType
from wavediff.client.recon_inputs import check_recon_upload, read_points, sniff_recon

RNG = np.random.default_rng(7)
PTS = RNG.uniform(-1, 1, (300, 3))


def npy(a: np.ndarray, fortran: bool = False) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asfortranarray(a) if fortran else a)
    return buf.getvalue()


def ply(points: np.ndarray, fmt: str = "ascii", faces: int = 0, extra: bool = False) -> bytes:
    props = "property float x\nproperty float y\nproperty float z\n" + ("property uchar red\n" if extra else "")
    head = (f"ply\nformat {fmt} 1.0\ncomment made by a test\nelement vertex {len(points)}\n{props}"
            f"element face {faces}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    if fmt == "ascii":
        rows = "".join(" ".join(f"{v:.6f}" for v in p) + (" 7" if extra else "") + "\n" for p in points)
        return head + rows.encode()
    order = "<" if fmt == "binary_little_endian" else ">"
    row = order + "fff" + ("B" if extra else "")
    return head + b"".join(struct.pack(row, *p, *([7] if extra else [])) for p in points.astype(np.float32))


def png(w: int, h: int, color: int = 255) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (color, color, color)).save(buf, "PNG")
    return buf.getvalue()


def jpeg(w: int, h: int) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (200, 100, 50)).save(buf, "JPEG")
    return buf.getvalue()


@pytest.mark.parametrize(("data", "file_type", "atol"), [
    (npy(PTS), "npy", 0), (npy(PTS.astype(np.float32)), "npy", 0), (npy(PTS.astype(np.float16)), "npy", 0),
    (npy(PTS, fortran=True), "npy", 0), (npy(PTS.astype(">f4")), "npy", 0),
    (ply(PTS), "ply", 1e-6), (ply(PTS, extra=True), "ply", 1e-6),
    (ply(PTS, "binary_little_endian"), "ply", 1e-6), (ply(PTS, "binary_big_endian", extra=True), "ply", 1e-6),
    ("".join(f"{x} {y} {z}\n" for x, y, z in PTS).encode(), "xyz", 0),
    (("# scan\n" + "".join(f"{x},{y},{z},0.5\n" for x, y, z in PTS)).encode(), "xyz", 0),
    (f"{len(PTS)}\n".encode() + "".join(f"{x} {y} {z}\n" for x, y, z in PTS).encode(), "pts", 0),
])
def test_point_formats_read_as_numpy_does(data: bytes, file_type: str, atol: float) -> None:
    assert sniff_recon(data) == file_type
    got = np.frombuffer(read_points(data, file_type), dtype=np.float64).reshape(-1, 3)
    if file_type == "npy":
        want = np.load(io.BytesIO(data)).astype(np.float64)
    else:
        want = PTS.astype(np.float32).astype(np.float64) if file_type == "ply" else PTS
    np.testing.assert_allclose(got, want, atol=atol, rtol=0)
    up = check_recon_upload(data)
    assert (up.kind, up.file_type, up.count) == ("points", file_type, len(PTS))


@pytest.mark.parametrize(("data", "match"), [
    (npy(PTS[:100]), "100 points; at least 256"),
    (npy(np.where(np.arange(900).reshape(300, 3) == 400, np.nan, PTS)), "point 133 has a NaN"),
    (npy(np.where(np.arange(900).reshape(300, 3) == 5, np.inf, PTS)), "point 1 has a NaN or infinite"),
    (npy(np.zeros((300, 3))), "coincide"),
    (npy(PTS[:, :2]), r"shape \(300, 2\)"),
    (npy(PTS.astype(np.int32)), "float16, float32 or float64"),
    (npy(PTS)[:-100], "holds"),
    (ply(PTS, faces=4), "it is a mesh; send meshes to /v1/invert"),
    (ply(PTS, "binary_little_endian")[:-40], "declares 300 vertices"),
    (ply(PTS)[:-2000], "declares 300 vertices but holds"),
    (b"ply\nformat ascii 1.0\nelement vertex 300\nproperty float a\nend_header\n", "no x, y and z"),
    ("".join(f"{x} {y} {z}\n" for x, y, z in PTS).encode() + b"1 2 banana\n", "line 301 is not 'x y z'"),
])
def test_bad_point_clouds_are_refused_with_a_reason(data: bytes, match: str) -> None:
    with pytest.raises(InvalidInput, match=match):
        check_recon_upload(data)


def test_images_are_checked_from_their_headers() -> None:
    up = check_recon_upload(png(120, 80))
    assert (up.kind, up.file_type, up.width, up.height) == ("image", "png", 120, 80)
    up = check_recon_upload(jpeg(64, 200))
    assert (up.file_type, up.width, up.height) == ("jpeg", 64, 200)
    with pytest.raises(InvalidInput, match="at least 32"):
        check_recon_upload(png(16, 200))
    with pytest.raises(ImageTooLarge, match="5000×40"):
        check_recon_upload(png(5000, 40))
    lying = bytearray(png(64, 64))
    lying[16:24] = struct.pack(">II", 100_000, 100_000)  # the IHDR claims a 10¹⁰-pixel image
    with pytest.raises(ImageTooLarge):
        check_recon_upload(bytes(lying))
    with pytest.raises(InvalidInput, match="truncated"):
        check_recon_upload(jpeg(64, 64)[:20])


@pytest.mark.parametrize(("data", "what"), [
    (b"PK\x03\x04" + b"\0" * 100, "a zip archive"), (b"GIF89a" + b"\0" * 100, "binary data"),
    (b"hello world\nthis is text\n", "text in no point-cloud format"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "a mesh (OBJ): send meshes to /v1/invert"),
])
def test_other_files_are_415(data: bytes, what: str) -> None:
    with pytest.raises(UnsupportedMediaType, match=re.escape(what)):
        check_recon_upload(data)


def test_image_preparation_ignores_background_framing_and_size() -> None:
    """The same object on white at 128² and on dark grey, smaller and off-centre, at 300²: the same input."""
    from wavediff.models.representation.inputs import prepare_image

    a = np.full((128, 128, 3), 255, np.uint8)
    a[30:100, 40:80] = (90, 120, 200)
    b = np.full((300, 300, 3), 40, np.uint8)
    b[170:240, 20:60] = (90, 120, 200)  # 70 × 40 again, elsewhere
    pa, pb = prepare_image(a), prepare_image(b)
    assert pa.shape == (2, 64, 64) and np.abs(pa[0] - pb[0]).max() < 0.05  # masks agree
    assert pa[0].sum() > 300 and (pa[1] <= 0).all() and (pb[1] >= 0).all()  # shading is relative to background
    rgba = np.zeros((100, 100, 4), np.uint8)
    rgba[20:80, 30:60] = (10, 10, 10, 255)  # alpha decides, not colour
    assert prepare_image(rgba)[0].sum() > 300
    with pytest.raises(ValueError, match="no object"):
        prepare_image(np.full((64, 64, 3), 128, np.uint8))


def test_cloud_normalisation_is_the_mesh_frame() -> None:
    from wavediff.models.representation.inputs import normalize_cloud

    pts = PTS * [3.0, 1.0, 0.5] + [10, -4, 2]
    out = normalize_cloud(pts)
    assert np.isclose(np.ptp(out, axis=0).max(), 1.8) and np.allclose(out.min(0) + out.max(0), 0, atol=1e-6)
    with pytest.raises(ValueError, match="coincide"):
        normalize_cloud(np.ones((10, 3)))
