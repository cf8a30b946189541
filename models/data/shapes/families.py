"""Procedural ``chair``, ``armchair`` and ``table`` families with real structural variety, and the
registry of every family (airplane, cabinet and lamp live in their own modules).

Frame: y up, front toward +z, floor at y = 0 before normalisation. Every shape is deterministic per
(family, seed) and records its part layout (part name → bounding box in the normalised frame), which
the part-manipulation benchmarks use as ground-truth regions.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from wavediff.models.data.shapes.airplane import make_airplane
from wavediff.models.data.shapes.cabinet import make_cabinet
from wavediff.models.data.shapes.lamp import make_lamp
from wavediff.models.data.shapes.primitives import Cylinder, Primitive, box_from_bounds
from wavediff.models.data.shapes.shape import ProceduralShape


def _leg(style: str, x: float, z: float, y0: float, y1: float, t: float) -> Primitive:
    if style == "round":
        return Cylinder((x, (y0 + y1) / 2, z), t / 2, (y1 - y0) / 2, axis=1)
    return box_from_bounds((x - t / 2, y0, z - t / 2), (x + t / 2, y1, z + t / 2))


def _four_legs(parts: list, r: np.random.Generator, w: float, d: float, top: float, t: float,
               style: str, stretchers: bool, name: str = "legs") -> None:
    inset = r.uniform(0.0, 0.06)
    xs = (-w / 2 + inset + t / 2, w / 2 - inset - t / 2)
    zs = (-d / 2 + inset + t / 2, d / 2 - inset - t / 2)
    for x in xs:
        for z in zs:
            parts.append((name, _leg(style, x, z, 0.0, top, t)))
    if stretchers:
        y = r.uniform(0.12, 0.3) * top
        s = t * 0.6
        for x in xs:  # side stretchers (front-back)
            parts.append((name, box_from_bounds((x - s / 2, y - s / 2, zs[0]), (x + s / 2, y + s / 2, zs[1]))))
        if r.random() < 0.5:
            for z in zs:
                parts.append((name, box_from_bounds((xs[0], y - s / 2, z - s / 2), (xs[1], y + s / 2, z + s / 2))))


def _pedestal(parts: list, r: np.random.Generator, top: float, radius: float, name: str = "base") -> None:
    col = r.uniform(0.035, 0.07)
    parts.append((name, Cylinder((0.0, top / 2, 0.0), col, top / 2, axis=1)))
    if r.random() < 0.5:  # disc foot
        parts.append((name, Cylinder((0.0, 0.02, 0.0), radius, 0.02, axis=1)))
    else:  # cross foot
        t = r.uniform(0.05, 0.08)
        parts.append((name, box_from_bounds((-radius, 0.0, -t / 2), (radius, t, t / 2))))
        parts.append((name, box_from_bounds((-t / 2, 0.0, -radius), (t / 2, t, radius))))


def make_chair(seed: int) -> ProceduralShape:
    r = np.random.default_rng([seed, 1])
    w, d = r.uniform(0.42, 0.62), r.uniform(0.40, 0.58)
    seat_h, seat_t = r.uniform(0.38, 0.5), r.uniform(0.05, 0.09)
    leg_t = r.uniform(0.05, 0.085)
    round_seat = r.random() < 0.2
    base = r.choice(["four", "four", "four", "pedestal", "sled"])
    back = r.choice(["solid", "slatted", "barred", "solid"])
    arms = bool(r.random() < 0.3)
    leg_style = r.choice(["square", "round"])
    parts: list[tuple[str, Primitive]] = []
    y0 = seat_h - seat_t
    if round_seat:
        parts.append(("seat", Cylinder((0.0, seat_h - seat_t / 2, 0.0), max(w, d) / 2, seat_t / 2, axis=1)))
        w = d = max(w, d) / np.sqrt(2) * 1.35
    else:
        parts.append(("seat", box_from_bounds((-w / 2, y0, -d / 2), (w / 2, seat_h, d / 2))))
    if base == "four":
        _four_legs(parts, r, w, d, y0, leg_t, leg_style, bool(r.random() < 0.5))
    elif base == "pedestal":
        _pedestal(parts, r, y0, r.uniform(0.22, 0.3), name="legs")
    else:  # sled: a closed runner loop on each side
        t = leg_t * 0.8
        for x in (-w / 2 + t / 2, w / 2 - t / 2):
            for z in (-d / 2 + t / 2, d / 2 - t / 2):
                parts.append(("legs", _leg("square", x, z, 0.0, y0, t)))
            parts.append(("legs", box_from_bounds((x - t / 2, 0.0, -d / 2), (x + t / 2, t, d / 2))))
    back_h = r.uniform(0.3, 0.5)
    back_t = r.uniform(0.045, 0.08)
    z0 = -d / 2
    bz = (z0, z0 + back_t)
    top = seat_h + back_h
    if back == "solid":
        parts.append(("back", box_from_bounds((-w / 2, seat_h, bz[0]), (w / 2, top, bz[1]))))
    else:
        post = r.uniform(0.045, 0.07)
        for x in (-w / 2 + post / 2, w / 2 - post / 2):
            parts.append(("back", box_from_bounds((x - post / 2, seat_h, bz[0]), (x + post / 2, top, bz[1]))))
        rail = r.uniform(0.05, 0.1)
        parts.append(("back", box_from_bounds((-w / 2, top - rail, bz[0]), (w / 2, top, bz[1]))))
        k = int(r.integers(2, 5))
        if back == "slatted":
            xs = np.linspace(-w / 2 + post, w / 2 - post, k + 2)[1:-1]
            st = r.uniform(0.04, 0.06)
            for x in xs:
                parts.append(("back", box_from_bounds((x - st / 2, seat_h, bz[0]), (x + st / 2, top, bz[1]))))
        else:
            ys = np.linspace(seat_h, top - rail, k + 1)[1:]
            bt = r.uniform(0.04, 0.06)
            for y in ys[:-1]:
                parts.append(("back", box_from_bounds((-w / 2, y - bt / 2, bz[0]), (w / 2, y + bt / 2, bz[1]))))
    if arms:
        ah = seat_h + r.uniform(0.18, 0.26)
        at = r.uniform(0.05, 0.08)
        for x in (-w / 2 + at / 2, w / 2 - at / 2):
            parts.append(("arms", box_from_bounds((x - at / 2, ah - at, z0), (x + at / 2, ah, d / 2))))
            parts.append(("arms", box_from_bounds((x - at / 2, seat_h, d / 2 - at), (x + at / 2, ah, d / 2))))
    attrs = {"base": str(base), "back": str(back), "arms": arms, "round_seat": round_seat,
             "leg_style": str(leg_style)}
    return ProceduralShape("chair", seed, parts, attrs)


def make_armchair(seed: int) -> ProceduralShape:
    """An upholstered armchair: a body of rounded blocks (arms, back, seat frame) holding a seat cushion,
    a back cushion that may recline, and loose pillows, with seams between the pieces. The ``chair``
    family's boxes and slats have none of these, which real armchairs and lounge chairs are made of."""
    r = np.random.default_rng([seed, 3])
    w, d = r.uniform(0.75, 1.0), r.uniform(0.65, 0.9)
    soft = r.uniform(0.01, 0.045)  # edge rounding of the upholstery
    arms = bool(r.random() < 0.85)
    arm_w = r.uniform(0.08, 0.2) if arms else 0.0
    base = r.choice(["plinth", "legs", "legs"])
    y_b = 0.0 if base == "plinth" else r.uniform(0.05, 0.16)
    seat_top = y_b + r.uniform(0.2, 0.38)
    cushion_t = r.uniform(0.08, 0.15)
    back_t = r.uniform(0.1, 0.2)
    top = seat_top + r.uniform(0.2, 0.5)
    gap = r.uniform(0.0, 0.015)  # seam between cushions and body
    parts: list[tuple[str, Primitive]] = []
    if base == "legs":
        t = r.uniform(0.04, 0.07)
        style = str(r.choice(["square", "round"]))
        for x in (-w / 2 + t, w / 2 - t):
            for z in (-d / 2 + t, d / 2 - t):
                parts.append(("legs", _leg(style, x, z, 0.0, y_b + 0.02, t)))
    frame_top = seat_top - cushion_t - gap
    inner = w / 2 - arm_w
    parts.append(("seat", box_from_bounds((-inner, y_b, -d / 2), (inner, frame_top, d / 2), soft / 2)))
    parts.append(("back", box_from_bounds((-w / 2, y_b, -d / 2), (w / 2, top, -d / 2 + back_t), soft)))
    if arms:
        arm_top = min(seat_top + r.uniform(0.08, 0.3), top)
        front = d / 2 - r.uniform(0.0, 0.06)
        rolled = r.uniform(soft, max(soft, arm_w * 0.45))  # up to a rolled arm, round across its width
        for sign in (-1, 1):
            lo, hi = (sign * w / 2, y_b, -d / 2), (sign * inner, arm_top, front)
            parts.append(("arms", box_from_bounds(tuple(np.minimum(lo, hi)), tuple(np.maximum(lo, hi)), rolled)))
    cx = inner - gap
    recline = r.uniform(0.0, 0.3)
    bc_t = r.uniform(0.08, 0.16)
    bc_h = (top - seat_top) * r.uniform(0.8, 1.0)
    bc_z = -d / 2 + back_t + gap + bc_t / 2 + np.sin(recline) * bc_h / 2
    parts.append(("back", box_from_bounds((-cx, seat_top, bc_z - bc_t / 2), (cx, seat_top + bc_h, bc_z + bc_t / 2),
                                          min(soft * 1.5, bc_t / 2.5), recline)))
    seat_back = -d / 2 + back_t + gap
    overhang = r.uniform(0.0, 0.03)
    parts.append(("seat", box_from_bounds((-cx, frame_top + gap, seat_back), (cx, seat_top, d / 2 + overhang),
                                          min(soft * 1.5, cushion_t / 2.5))))
    pillows = int(r.choice([0, 0, 1, 2]))
    for i in range(pillows):
        pw, pt = r.uniform(0.2, max(0.2, min(0.35, cx))), r.uniform(0.07, 0.12)
        x = 0.0 if pillows == 1 else (-1) ** i * (cx - pw / 2)
        z = bc_z + bc_t / 2 + pt / 2 + np.sin(recline) * pw / 4
        lo, hi = (x - pw / 2, seat_top, z - pt / 2), (x + pw / 2, seat_top + pw, z + pt / 2)
        parts.append(("pillows", box_from_bounds(lo, hi, pt * 0.4, recline + r.uniform(0.1, 0.3))))
    attrs = {"base": str(base), "arms": arms, "pillows": pillows, "reclined": bool(recline > 0.15)}
    return ProceduralShape("armchair", seed, parts, attrs)


def make_table(seed: int) -> ProceduralShape:
    r = np.random.default_rng([seed, 2])
    round_top = r.random() < 0.3
    w = r.uniform(0.8, 1.5)
    d = w if round_top else r.uniform(0.5, min(0.95, w))
    h, top_t = r.uniform(0.65, 0.8), r.uniform(0.04, 0.07)
    leg_t = r.uniform(0.07, 0.11)
    base = r.choice(["four", "four", "pedestal", "trestle"])
    parts: list[tuple[str, Primitive]] = []
    y0 = h - top_t
    if round_top:
        parts.append(("top", Cylinder((0.0, h - top_t / 2, 0.0), w / 2, top_t / 2, axis=1)))
        w = d = w / np.sqrt(2)
    else:
        parts.append(("top", box_from_bounds((-w / 2, y0, -d / 2), (w / 2, h, d / 2))))
    shelf = drawers = False
    if base == "four":
        _four_legs(parts, r, w, d, y0, leg_t, str(r.choice(["square", "round"])), bool(r.random() < 0.4))
        shelf = bool(r.random() < 0.3)
        if shelf:
            parts.append(("shelf", box_from_bounds((-w / 2 + leg_t, 0.15, -d / 2 + leg_t),
                                                   (w / 2 - leg_t, 0.15 + top_t, d / 2 - leg_t))))
        drawers = bool(not round_top and r.random() < 0.3)
        if drawers:
            dh = r.uniform(0.1, 0.16)
            parts.append(("drawers", box_from_bounds((-w / 2 + leg_t, y0 - dh, -d / 2 + leg_t),
                                                     (w / 2 - leg_t, y0, d / 2 - leg_t))))
    elif base == "pedestal":
        _pedestal(parts, r, y0, r.uniform(0.25, 0.4) * max(w, 1.0), name="legs")
    else:  # trestle: two end slabs joined by a beam
        st = r.uniform(0.06, 0.1)
        for x in (-w / 2 + 0.1, w / 2 - 0.1):
            parts.append(("legs", box_from_bounds((x - st / 2, 0.0, -d / 2 + 0.05), (x + st / 2, y0, d / 2 - 0.05))))
        parts.append(("legs", box_from_bounds((-w / 2 + 0.1, 0.25, -st / 2), (w / 2 - 0.1, 0.25 + st, st / 2))))
    attrs = {"base": str(base), "round_top": round_top, "shelf": shelf, "drawers": drawers}
    return ProceduralShape("table", seed, parts, attrs)


FAMILIES: dict[str, Callable[[int], ProceduralShape]] = {
    "chair": make_chair, "armchair": make_armchair, "table": make_table,
    "airplane": make_airplane, "cabinet": make_cabinet, "lamp": make_lamp,
}


def make_shape(family: str, seed: int) -> ProceduralShape:
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; choose one of {sorted(FAMILIES)}")
    return FAMILIES[family](seed)
