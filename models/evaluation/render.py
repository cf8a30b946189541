"""Small offscreen renderer with no OpenGL: a numpy z-buffer rasteriser for galleries and reports.

Why numpy: servers and CI have no display and often no EGL/OSMesa; a vectorised rasteriser renders a
20k-face mesh in a fraction of a second, which is all a gallery needs.

View: orthographic 3/4 view of the normalised frame ([-1, 1]³, y up, front toward +z), camera in front,
to the right and above. The frame is fixed (the whole cube always fits), so shapes rendered side by side
keep their relative sizes; a mesh that leaves the cube is fitted instead of clipped.
Shading: flat, two-sided Lambert (one directional light plus ambient), per face.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image, ImageDraw, ImageFont

BASE_COLOR = (0.66, 0.72, 0.84)
BACKGROUND = (255, 255, 255)
YAW_DEG = 40.0  # camera azimuth from +z toward +x
PITCH_DEG = 25.0  # camera elevation above the horizon
AMBIENT = 0.3
_MAX_CANDIDATES = 2_000_000  # pixel candidates per rasterisation batch: bounds memory to ~100 MB


def _camera(yaw_deg: float = YAW_DEG, pitch_deg: float = PITCH_DEG) -> np.ndarray:
    """Rows: image right, image up, toward the camera (a rotation from world to view space)."""
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    toward = np.array([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)])
    right = np.cross([0.0, 1.0, 0.0], toward)
    right /= np.linalg.norm(right)
    up = np.cross(toward, right)
    return np.stack([right, up, toward])


def _light(view: np.ndarray) -> np.ndarray:
    """Key light from the camera side, raised and shifted left, so the three visible cube faces differ."""
    d = view[2] + 0.6 * view[1] - 0.35 * view[0]
    return d / np.linalg.norm(d)


def _frame_half_width(view: np.ndarray, verts: np.ndarray, fit: bool | None) -> tuple[np.ndarray, float]:
    """(centre in view xy, half width): the projected unit cube, or the mesh's own bounds if it leaves it."""
    if fit is None:
        fit = bool(len(verts)) and float(np.abs(verts).max()) > 1.0
    if not fit:
        return np.zeros(2), 1.02 * float(np.abs(view[:2]).sum(axis=1).max())
    xy = verts @ view[:2].T
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    return (lo + hi) / 2.0, 0.55 * float(max((hi - lo).max(), 1e-9))


def _to_screen(verts: np.ndarray, view: np.ndarray, size: int, fit: bool | None) -> np.ndarray:
    """(V, 3) world → (V, 3) [pixel x, pixel y, depth]; larger depth is nearer the camera."""
    centre, half = _frame_half_width(view, verts, fit)
    v = verts @ view.T
    sx = ((v[:, 0] - centre[0]) / half + 1.0) * 0.5 * size
    sy = (1.0 - (v[:, 1] - centre[1]) / half) * 0.5 * size
    return np.stack([sx, sy, v[:, 2]], axis=1)


def project(points: np.ndarray, size: int = 256, fit: bool | None = None) -> np.ndarray:
    """(N, 3) world points → (N, 3) [pixel x, pixel y, depth] exactly as ``render_mesh`` places them
    (for a mesh, pass its vertices, since ``fit`` None depends on the extent)."""
    return _to_screen(np.asarray(points, dtype=np.float64).reshape(-1, 3), _camera(), size, fit)


def rasterize(tri: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer (T, 3, 3) screen triangles → (face index or -1, depth) per pixel, each (H, W).

    Pixel centres are sampled at (i + 0.5); each triangle tests only the pixels of its bounding box,
    in batches, and the nearest candidate per pixel wins (an exact, order-independent depth test).
    """
    face_buf = np.full(height * width, -1, dtype=np.int64)
    depth_buf = np.full(height * width, -np.inf)
    x, y, z = tri[:, :, 0], tri[:, :, 1], tri[:, :, 2]
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    x0 = np.clip(np.floor(x.min(axis=1) - 0.5), 0, width).astype(np.int64)
    x1 = np.clip(np.ceil(x.max(axis=1) - 0.5), -1, width - 1).astype(np.int64)
    y0 = np.clip(np.floor(y.min(axis=1) - 0.5), 0, height).astype(np.int64)
    y1 = np.clip(np.ceil(y.max(axis=1) - 0.5), -1, height - 1).astype(np.int64)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    keep = (np.abs(area) > 1e-12) & (bw > 0) & (bh > 0)
    faces = np.flatnonzero(keep)
    counts = bw[faces] * bh[faces]
    csum = np.cumsum(counts)
    start = 0
    while start < len(faces):
        base = int(csum[start - 1]) if start else 0
        stop = max(int(np.searchsorted(csum, base + _MAX_CANDIDATES, side="right")), start + 1)
        sel, cnt = faces[start:stop], counts[start:stop]
        start = stop
        f = np.repeat(sel, cnt)
        off = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        px = x0[f] + off % bw[f]
        py = y0[f] + off // bw[f]
        cx, cy = px + 0.5, py + 0.5
        xf, yf = x[f], y[f]
        # Edge functions, normalised by the signed area: the barycentric weights of the pixel centre.
        w0 = ((xf[:, 2] - xf[:, 1]) * (cy - yf[:, 1]) - (yf[:, 2] - yf[:, 1]) * (cx - xf[:, 1])) / area[f]
        w1 = ((xf[:, 0] - xf[:, 2]) * (cy - yf[:, 2]) - (yf[:, 0] - yf[:, 2]) * (cx - xf[:, 2])) / area[f]
        w2 = 1.0 - w0 - w1
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        if not inside.any():
            continue
        f, w0, w1, w2 = f[inside], w0[inside], w1[inside], w2[inside]
        pix = py[inside] * width + px[inside]
        zf = z[f]
        depth = w0 * zf[:, 0] + w1 * zf[:, 1] + w2 * zf[:, 2]
        _resolve(pix, depth, f, depth_buf, face_buf)
    return face_buf.reshape(height, width), depth_buf.reshape(height, width)


def _resolve(pix: np.ndarray, depth: np.ndarray, face: np.ndarray, depth_buf: np.ndarray,
             face_buf: np.ndarray) -> None:
    """Keep, per pixel, the nearest of these candidates if it is nearer than what the buffer holds."""
    order = np.lexsort((-depth, pix))
    pix, depth, face = pix[order], depth[order], face[order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    pix, depth, face = pix[first], depth[first], face[first]
    nearer = depth > depth_buf[pix]
    depth_buf[pix[nearer]] = depth[nearer]
    face_buf[pix[nearer]] = face[nearer]


def _shade(normals: np.ndarray, view: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """Flat two-sided Lambert: normals are flipped toward the camera so open or mis-oriented meshes shade."""
    n = normals * np.where(normals @ view[2] < 0, -1.0, 1.0)[:, None]
    lam = np.clip(n @ _light(view), 0.0, 1.0)
    return np.clip(colors * (AMBIENT + (1.0 - AMBIENT) * lam)[:, None], 0.0, 1.0)


def _downsample(img: np.ndarray, factor: int) -> np.ndarray:
    if factor == 1:
        return img
    h, w, c = img.shape
    return img.reshape(h // factor, factor, w // factor, factor, c).mean(axis=(1, 3))


def _background(size: int, background: tuple[int, int, int]) -> np.ndarray:
    return np.broadcast_to(np.asarray(background, dtype=np.float64) / 255.0, (size, size, 3)).copy()


def render_mesh(mesh: trimesh.Trimesh, size: int = 256, *, face_colors: np.ndarray | None = None,
                color: tuple[float, float, float] = BASE_COLOR,
                background: tuple[int, int, int] = BACKGROUND, fit: bool | None = None,
                supersample: int = 2, yaw_deg: float = YAW_DEG, pitch_deg: float = PITCH_DEG) -> np.ndarray:
    """Render ``mesh`` to an (size, size, 3) uint8 image.

    ``face_colors`` (F, 3) in [0, 1] or uint8 overrides the single ``color``; ``fit`` None fits the view to
    the mesh only when it leaves [-1, 1]³; ``supersample`` renders k× larger and box-filters (anti-aliasing);
    ``yaw_deg``/``pitch_deg`` move the camera (azimuth from +z toward +x, elevation).
    """
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    ss = max(1, int(supersample))
    img = _background(size * ss, background)
    if len(faces) == 0:
        return (_downsample(img, ss) * 255.0 + 0.5).astype(np.uint8)
    view = _camera(yaw_deg, pitch_deg)
    screen = _to_screen(verts, view, size * ss, fit)
    tri_world = verts[faces]
    normals = np.cross(tri_world[:, 1] - tri_world[:, 0], tri_world[:, 2] - tri_world[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    if face_colors is None:
        cols = np.broadcast_to(np.asarray(color, dtype=np.float64), (len(faces), 3))
    else:
        cols = np.asarray(face_colors, dtype=np.float64)[:, :3]
        cols = cols / 255.0 if cols.max() > 1.0 else cols
    shaded = _shade(normals, view, cols)
    face_buf, _ = rasterize(screen[faces], size * ss, size * ss)
    hit = face_buf >= 0
    img[hit] = shaded[face_buf[hit]]
    return (_downsample(img, ss) * 255.0 + 0.5).astype(np.uint8)


def render_points(points: np.ndarray, size: int = 256, *, radius: float = 1.5,
                  color: tuple[float, float, float] = BASE_COLOR,
                  background: tuple[int, int, int] = BACKGROUND, fit: bool | None = None) -> np.ndarray:
    """Render an (N, 3) point cloud as depth-tested disks (radius in output pixels), darker farther away."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ss = 2
    img = _background(size * ss, background)
    if len(pts):
        view = _camera()
        s = _to_screen(pts, view, size * ss, fit)
        r = max(radius * ss, 0.5)
        ry = np.arange(-int(np.ceil(r)), int(np.ceil(r)) + 1)
        dx, dy = np.meshgrid(ry, ry)
        disk = (dx**2 + dy**2) <= r * r
        dx, dy = dx[disk], dy[disk]
        px = (np.floor(s[:, 0])[:, None] + dx).ravel().astype(np.int64)
        py = (np.floor(s[:, 1])[:, None] + dy).ravel().astype(np.int64)
        depth = np.repeat(s[:, 2], len(dx))
        idx = np.repeat(np.arange(len(pts)), len(dx))
        ok = (px >= 0) & (px < size * ss) & (py >= 0) & (py < size * ss)
        face_buf = np.full((size * ss) ** 2, -1, dtype=np.int64)
        depth_buf = np.full((size * ss) ** 2, -np.inf)
        _resolve(py[ok] * size * ss + px[ok], depth[ok], idx[ok], depth_buf, face_buf)
        z = s[:, 2]
        near = (z - z.min()) / max(float(np.ptp(z)), 1e-12)
        shaded = np.asarray(color)[None, :] * (0.35 + 0.65 * near)[:, None]
        hit = face_buf >= 0
        img.reshape(-1, 3)[hit] = shaded[face_buf[hit]]
    return (_downsample(img, ss) * 255.0 + 0.5).astype(np.uint8)


def _label_font(height: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:

    try:
        return ImageFont.load_default(size=height)
    except TypeError:  # Pillow < 10.1 has only the fixed bitmap font
        return ImageFont.load_default()


def _fit_text(draw: ImageDraw.ImageDraw, text: str, font: ImageFont.FreeTypeFont | ImageFont.ImageFont,
              width: int) -> str:
    if draw.textlength(text, font=font) <= width:
        return text
    while text and draw.textlength(text + "…", font=font) > width:
        text = text[:-1]
    return text + "…"


def render_grid(meshes: Sequence[trimesh.Trimesh | np.ndarray], cols: int, size: int = 192,
                labels: Sequence[str] | None = None) -> np.ndarray:
    """Tile renders row-major into one image; (N, 3) point arrays are drawn as point clouds, and (H, W, 3)
    uint8 arrays are images, resized into their tile.

    With ``labels`` each tile gets a text strip below it (text longer than the tile is cut with '…').
    """
    if cols < 1:
        raise ValueError("cols must be at least 1")
    if labels is not None and len(labels) != len(meshes):
        raise ValueError(f"{len(labels)} labels for {len(meshes)} meshes")
    rows = max(1, -(-len(meshes) // cols))
    strip = 0 if labels is None else max(12, size // 10)
    tile_h = size + strip
    canvas = np.full((rows * tile_h, cols * size, 3), 255, dtype=np.uint8)
    for k, item in enumerate(meshes):
        r, c = divmod(k, cols)
        if isinstance(item, np.ndarray) and item.ndim == 3:
            tile = np.asarray(Image.fromarray(item[..., :3].astype(np.uint8)).resize((size, size), Image.BILINEAR))
        elif isinstance(item, np.ndarray):
            tile = render_points(item, size)
        else:
            tile = render_mesh(item, size)
        canvas[r * tile_h: r * tile_h + size, c * size: (c + 1) * size] = tile
    if labels is not None:
        image = Image.fromarray(canvas)
        draw = ImageDraw.Draw(image)
        font = _label_font(max(9, strip - 4))
        for k, text in enumerate(labels):
            r, c = divmod(k, cols)
            draw.text((c * size + 3, r * tile_h + size + 1), _fit_text(draw, str(text), font, size - 6),
                      fill=(20, 20, 20), font=font)
        canvas = np.asarray(image).copy()
    return canvas


def save_png(img: np.ndarray, path: str | Path) -> Path:
    """Write an (H, W, 3) uint8 array as PNG (parent folders created); returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(img, dtype=np.uint8)).save(out, format="PNG")
    return out
