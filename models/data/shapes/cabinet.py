"""Procedural ``cabinet``: cupboards, chests of drawers, sideboards, bookcases and wardrobes.

Frame: y up, front toward +z. A carcass (sides, top, bottom, back), open with shelves or closed by doors,
drawers or both, with knobs or bar handles, standing on a plinth, legs or feet, or on the floor. Parts:
``body``, ``fronts`` (doors and drawer fronts), ``shelves``, ``handles``, ``base``.

Panels, fronts' reveals and handles are sized against the longest side so that after normalisation they
are at least ``MIN_VOXELS`` voxels of the 64³ grid thick (airplane.py's rule); bar handles and their
standoffs at least ``BAR_VOXELS``, as thinner ones came loose in the 64³ pyramid (9 of 28 barred cabinets).
A closed carcass (doors, drawers) is solid behind its fronts: its fronts' reveals are about one voxel, which
the pyramid closes, so a hollow one held a sealed cavity (a second surface inside, 6 of 21 with doors).
"""

from __future__ import annotations

import numpy as np

from wavediff.models.data.shapes.airplane import min_thickness
from wavediff.models.data.shapes.primitives import Cylinder, Primitive, box_from_bounds
from wavediff.models.data.shapes.shape import ProceduralShape

BAR_VOXELS = 2.0


def _handle(parts: list, r: np.random.Generator, style: str, x: float, y: float, z: float, t: float,
            vertical: bool) -> None:
    """A knob (a short cylinder along z) or a bar handle on two standoffs, on a front at depth ``z``."""
    if style == "knob":
        parts.append(("handles", Cylinder((x, y, z + t * 0.75), t * r.uniform(0.7, 1.0), t * 0.75, axis=2)))
        return
    half = t * r.uniform(2.0, 3.0)
    lo, hi = (np.array([x - half, y - t / 2, z + t]), np.array([x + half, y + t / 2, z + 2 * t]))
    if vertical:
        lo, hi = np.array([x - t / 2, y - half, z + t]), np.array([x + t / 2, y + half, z + 2 * t])
    parts.append(("handles", box_from_bounds(tuple(lo), tuple(hi))))
    for end in (-1, 1):
        c = np.array([x, y, 0.0])
        c[1 if vertical else 0] += end * (half - t / 2)
        parts.append(("handles", box_from_bounds((c[0] - t / 2, c[1] - t / 2, z), (c[0] + t / 2, c[1] + t / 2, z + t))))


def make_cabinet(seed: int) -> ProceduralShape:
    r = np.random.default_rng([seed, 5])
    shape = str(r.choice(["cupboard", "chest", "sideboard", "bookcase", "wardrobe"]))
    w, h, d = {"cupboard": (r.uniform(0.5, 0.9), r.uniform(0.7, 1.1), r.uniform(0.35, 0.55)),
               "chest": (r.uniform(0.6, 1.0), r.uniform(0.6, 1.1), r.uniform(0.4, 0.55)),
               "sideboard": (r.uniform(1.2, 1.8), r.uniform(0.6, 0.9), r.uniform(0.4, 0.55)),
               "bookcase": (r.uniform(0.6, 1.1), r.uniform(1.0, 1.8), r.uniform(0.25, 0.4)),
               "wardrobe": (r.uniform(0.8, 1.3), r.uniform(1.5, 1.9), r.uniform(0.5, 0.65))}[shape]
    base = str(r.choice(["plinth", "legs", "feet", "floor"]))
    y0 = {"plinth": r.uniform(0.04, 0.1), "legs": r.uniform(0.1, 0.25), "feet": r.uniform(0.03, 0.06),
          "floor": 0.0}[base]
    longest = max(w, d, h + y0)
    t = max(min_thickness(longest), longest * r.uniform(0.025, 0.04))  # panel thickness
    parts: list[tuple[str, Primitive]] = []
    x0, x1, z0, z1, top = -w / 2, w / 2, -d / 2, d / 2, y0 + h

    # Base.
    if base == "plinth":
        inset = r.uniform(0.0, 0.04)
        parts.append(("base", box_from_bounds((x0 + inset, 0.0, z0 + inset), (x1 - inset, y0, z1 - inset))))
    elif base in ("legs", "feet"):
        lt = max(t, longest * r.uniform(0.035, 0.06))
        round_legs = bool(r.random() < 0.5)
        for x in (x0 + lt, x1 - lt):
            for z in (z0 + lt, z1 - lt):
                if round_legs:
                    parts.append(("base", Cylinder((x, y0 / 2 + t / 4, z), lt / 2, y0 / 2 + t / 4, axis=1)))
                else:
                    leg = box_from_bounds((x - lt / 2, 0.0, z - lt / 2), (x + lt / 2, y0 + t / 2, z + lt / 2))
                    parts.append(("base", leg))

    # Carcass: sides, bottom, top (maybe overhanging), back.
    over = r.uniform(0.0, 0.04) if r.random() < 0.5 else 0.0
    for x in (x0, x1 - t):
        parts.append(("body", box_from_bounds((x, y0, z0), (x + t, top - t, z1))))
    parts.append(("body", box_from_bounds((x0, y0, z0), (x1, y0 + t, z1))))
    parts.append(("body", box_from_bounds((x0 - over, top - t, z0), (x1 + over, top, z1 + over))))
    parts.append(("body", box_from_bounds((x0, y0, z0), (x1, top, z0 + t))))

    # Inside: shelves (and a divider in wide cabinets), seen where the front is open.
    front = {"cupboard": ["doors", "doors", "open", "mixed"], "chest": ["drawers"],
             "sideboard": ["doors", "mixed", "drawers", "open"], "bookcase": ["open", "open", "doors"],
             "wardrobe": ["doors", "doors", "mixed"]}[shape]
    front_kind = str(r.choice(front))
    inner_lo, inner_hi = y0 + t, top - t
    if front_kind != "open":  # closed: solid behind the fronts (see the module's docstring)
        parts.append(("body", box_from_bounds((x0, inner_lo - t / 2, z0), (x1, inner_hi + t / 2, z1))))
    else:
        n_shelves = int(r.integers(1, 5)) if shape != "bookcase" else int(r.integers(3, 6))
        for y in np.linspace(inner_lo, inner_hi, n_shelves + 2)[1:-1]:
            parts.append(("shelves", box_from_bounds((x0 + t, y - t / 2, z0 + t), (x1 - t, y + t / 2, z1 - t * 0.5))))
        if w > 1.1 and r.random() < 0.6:
            parts.append(("shelves", box_from_bounds((-t / 2, inner_lo, z0 + t), (t / 2, inner_hi, z1 - t * 0.5))))

    # Fronts: doors and drawers proud of the carcass by one panel, with a reveal between them.
    gap = max(min_thickness(longest, 1.0), longest * r.uniform(0.01, 0.02))
    zf = z1
    style = str(r.choice(["knob", "bar"]))
    ht = max(min_thickness(longest, BAR_VOXELS if style == "bar" else 1.2), longest * 0.012)
    drawer_top = inner_hi
    if front_kind in ("drawers", "mixed"):
        n_drawers = int(r.integers(3, 7)) if front_kind == "drawers" else int(r.integers(1, 3))
        band = (inner_hi - inner_lo) * (1.0 if front_kind == "drawers" else r.uniform(0.2, 0.35))
        cols = 2 if w > 1.2 and r.random() < 0.5 else 1
        edges = np.linspace(inner_hi - band, inner_hi, n_drawers + 1)
        xs = np.linspace(x0, x1, cols + 1)
        for ya, yb in zip(edges[:-1], edges[1:], strict=True):
            for xa, xb in zip(xs[:-1], xs[1:], strict=True):
                drawer = box_from_bounds((xa + gap / 2, ya + gap / 2, zf), (xb - gap / 2, yb - gap / 2, zf + t))
                parts.append(("fronts", drawer))
                _handle(parts, r, style, (xa + xb) / 2, (ya + yb) / 2 + (yb - ya) * 0.1, zf + t, ht, False)
        drawer_top = inner_hi - band
    if front_kind in ("doors", "mixed"):
        leaves = 1 if w < 0.7 else 2 if w < 1.3 else 3
        xs = np.linspace(x0, x1, leaves + 1)
        for k, (xa, xb) in enumerate(zip(xs[:-1], xs[1:], strict=True)):
            door = box_from_bounds((xa + gap / 2, inner_lo, zf), (xb - gap / 2, drawer_top - gap / 2, zf + t))
            parts.append(("fronts", door))
            hx = xb - 3 * ht if k % 2 == 0 else xa + 3 * ht
            hy = (inner_lo + drawer_top) / 2 + (drawer_top - inner_lo) * 0.15
            _handle(parts, r, style, hx, hy, zf + t, ht, True)
    attrs = {"shape": shape, "base": base, "front": front_kind, "handles": style, "overhang": bool(over > 0)}
    return ProceduralShape("cabinet", seed, parts, attrs)
