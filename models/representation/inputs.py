"""Reconstruction inputs as the encoders see them: a normalised point cloud, or a cropped two-channel image.

Both are normalised the way meshes are (the first arrow of the data flow), so training renders and samples
and a user's upload meet the networks in the same frame:
- points: centred on their bounding box, longest side scaled to [-0.9, 0.9], in the model's pose (y up,
  front toward +z); noise and any order are fine, rotation is not undone;
- images: background from the border pixels (or the alpha channel), cropped to the object with a 10%
  margin, resized to 64², as (foreground mask, shading) with the background at 0 — any background colour,
  framing and resolution give the same input.
"""

from __future__ import annotations

import numpy as np

HALF_EXTENT = 0.9
IMAGE_SIZE = 64  # side of the image encoder's input (ImageEncoder: 64 → 4 in four stride-2 steps)
FOREGROUND_THRESHOLD = 0.06  # |grey − background| above this is the object


def normalize_cloud(points: np.ndarray) -> np.ndarray:
    """(N, 3) → (N, 3) float32 in the mesh frame (bbox centre at 0, longest side 1.8)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"expected (N, 3) points, got shape {pts.shape}")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise ValueError("the points all coincide")
    return ((pts - (lo + hi) / 2.0) * (2.0 * HALF_EXTENT / extent)).astype(np.float32)


def _grey(rgb: np.ndarray) -> np.ndarray:
    return rgb[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], dtype=np.float32) / 255.0


def prepare_image(image: np.ndarray, size: int = IMAGE_SIZE) -> np.ndarray:
    """(H, W), (H, W, 3) or (H, W, 4) uint8 → (2, size, size) float32: foreground mask and shading.

    Raises ValueError when no object stands out from the background."""
    from PIL import Image

    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected a grey, RGB or RGBA image, got shape {img.shape}")
    grey = _grey(img)
    if img.shape[2] == 4 and img[..., 3].min() < 250:
        mask = img[..., 3] >= 128
        background = float(np.median(grey[~mask])) if (~mask).any() else 1.0
    else:
        border = np.concatenate([grey[0], grey[-1], grey[:, 0], grey[:, -1]])
        background = float(np.median(border))
        mask = np.abs(grey - background) > FOREGROUND_THRESHOLD
    if mask.sum() < 16:
        raise ValueError("no object found in the image: it looks like plain background")
    rows, cols = np.nonzero(mask)
    cy, cx = (rows.min() + rows.max()) / 2.0, (cols.min() + cols.max()) / 2.0
    half = 0.55 * max(rows.max() - rows.min() + 1, cols.max() - cols.min() + 1)
    shading = np.where(mask, grey - background, 0.0).astype(np.float32)
    planes = []
    for plane in (mask.astype(np.float32), shading):
        side = int(np.ceil(2 * half))
        canvas = np.zeros((side, side), dtype=np.float32)
        y0, x0 = int(round(cy - half)), int(round(cx - half))
        ys, xs = slice(max(0, y0), min(plane.shape[0], y0 + side)), slice(max(0, x0), min(plane.shape[1], x0 + side))
        canvas[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0] = plane[ys, xs]
        planes.append(np.asarray(Image.fromarray(canvas, mode="F").resize((size, size), Image.BILINEAR)))
    return np.stack(planes).astype(np.float32)


def load_points(data: bytes, file_type: str) -> np.ndarray:
    """An uploaded point file → (N, 3) float64, validated as at submission (:mod:`wavediff.client.recon_inputs`)."""
    from wavediff.client.recon_inputs import read_points

    return np.frombuffer(read_points(data, file_type), dtype=np.float64).reshape(-1, 3)


def load_image(data: bytes) -> np.ndarray:
    """An uploaded PNG/JPEG → (H, W, 3|4) uint8; the size limits were checked from its header, and
    Pillow's own decompression-bomb limit is set to the same pixel budget."""
    import io

    from PIL import Image, UnidentifiedImageError

    from wavediff.client.errors import InvalidInput
    from wavediff.client.recon_inputs import MAX_IMAGE_PIXELS

    Image.MAX_IMAGE_PIXELS = MAX_IMAGE_PIXELS
    try:
        with Image.open(io.BytesIO(data)) as img:
            img.load()
            has_alpha = img.mode in ("RGBA", "LA", "PA") or "transparency" in img.info
            return np.asarray(img.convert("RGBA" if has_alpha else "RGB"))
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as exc:
        raise InvalidInput("the image cannot be decoded (truncated or corrupt)") from exc
