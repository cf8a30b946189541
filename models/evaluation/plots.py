"""A histogram drawn with Pillow only (no matplotlib in the runtime image)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from PIL import Image, ImageDraw, ImageFont

_MARK_COLORS = ((214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14))


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def histogram_image(values: np.ndarray, *, bins: int = 30, title: str = "", xlabel: str = "",
                    marks: Mapping[str, float] | None = None, width: int = 720,
                    height: int = 420) -> np.ndarray:
    """(height, width, 3) uint8 histogram of ``values`` with labelled vertical lines at ``marks``."""
    vals = np.asarray(values, dtype=np.float64).ravel()
    vals = vals[np.isfinite(vals)]
    if len(vals) == 0:
        raise ValueError("no finite values to plot")
    lo, hi = float(vals.min()), float(vals.max())
    if hi <= lo:
        lo, hi = lo - 0.5 * max(abs(lo), 1e-12), hi + 0.5 * max(abs(hi), 1e-12)
    counts, edges = np.histogram(vals, bins=bins, range=(lo, hi))
    img = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    font, small = _font(15), _font(12)
    left, right, top, bottom = 60, 20, 36, 56
    pw, ph = width - left - right, height - top - bottom
    to_x = lambda v: left + (v - lo) / (hi - lo) * pw  # noqa: E731
    cmax = max(int(counts.max()), 1)
    for c, e0, e1 in zip(counts, edges[:-1], edges[1:], strict=True):
        if c:
            y = top + ph * (1 - c / cmax)
            draw.rectangle([to_x(e0), y, max(to_x(e1) - 1, to_x(e0)), top + ph], fill=(90, 120, 180))
    draw.line([left, top + ph, left + pw, top + ph], fill=(0, 0, 0))
    draw.line([left, top, left, top + ph], fill=(0, 0, 0))
    for k in range(5):
        v = lo + (hi - lo) * k / 4
        x = to_x(v)
        draw.line([x, top + ph, x, top + ph + 4], fill=(0, 0, 0))
        draw.text((x, top + ph + 6), _fmt(v), fill=(0, 0, 0), font=small, anchor="ma")
    for c in sorted({0, cmax // 2, cmax}):
        y = top + ph * (1 - c / cmax)
        draw.line([left - 4, y, left, y], fill=(0, 0, 0))
        draw.text((left - 6, y), str(c), fill=(0, 0, 0), font=small, anchor="rm")
    for k, (name, v) in enumerate((marks or {}).items()):
        x, color = to_x(float(v)), _MARK_COLORS[k % len(_MARK_COLORS)]
        for y in range(top, top + ph, 8):
            draw.line([x, y, x, min(y + 4, top + ph)], fill=color, width=2)
        text, ty = f"{name} {_fmt(float(v))}", top + 2 + 16 * k
        box = draw.textbbox((x + 3, ty), text, font=small)
        draw.rectangle([box[0] - 1, box[1] - 1, box[2] + 1, box[3] + 1], fill=(255, 255, 255))
        draw.text((x + 3, ty), text, fill=color, font=small)
    draw.text((width / 2, 8), title, fill=(0, 0, 0), font=font, anchor="ma")
    draw.text((left + pw / 2, height - 20), xlabel, fill=(0, 0, 0), font=small, anchor="ma")
    return np.asarray(img).copy()
