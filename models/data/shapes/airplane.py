"""Procedural ``airplane``: airliners, fighters and propeller planes.

Frame: y up, nose toward +z, span along x. A fuselage (a body with a round or pointed nose cone and a
tail that tapers and sweeps up), swept, tapered or delta wings with dihedral, a tailplane and a fin
(conventional, T-tail or twin fins), and engines under the wings, at the tail, in the fuselage or driving
propellers. Parts: ``fuselage``, ``wings``, ``tail``, ``engines``.

Thin parts are sized against the shape's longest side, so that after normalisation (longest side 1.8)
wings, fins and propeller blades are at least :data:`MIN_VOXELS` voxels of the 64³ grid thick and so
survive the 64³ TSDF and its wavelet pyramid.
"""

from __future__ import annotations

import numpy as np

from wavediff.models.data.shapes.primitives import Primitive, RoundCone, Slab, Turned, box_from_bounds
from wavediff.models.data.shapes.shape import HALF_EXTENT, ProceduralShape

MIN_VOXELS = 2.0  # thinnest part, in voxels of linspace(-1, 1, 64) after normalisation
_VOXEL_64 = 2.0 / 63


def min_thickness(longest: float, voxels: float = MIN_VOXELS) -> float:
    """Raw thickness that normalises to ``voxels`` voxels at 64³ for a shape whose longest side is ``longest``."""
    return voxels * _VOXEL_64 * longest / (2.0 * HALF_EXTENT)


def _planform(root_le: float, chord: float, span: float, sweep: float, taper: float,
              mirror: bool) -> tuple[tuple[float, float], ...]:
    """A trapezoid in (spanwise, chordwise) coordinates, counter-clockwise, root on the axis; leading
    edge at ``root_le`` (toward +z), swept back by ``sweep`` radians."""
    tip_le = root_le - span * np.tan(sweep)
    pts = [(0.0, root_le - chord), (span, tip_le - taper * chord), (span, tip_le), (0.0, root_le)]
    if mirror:
        pts = [(-x, z) for x, z in reversed(pts)]
    return tuple((float(x), float(z)) for x, z in pts)


def _wing_pair(parts: list, name: str, root_le: float, chord: float, span: float, sweep: float,
               taper: float, y: float, half: float, dihedral: float) -> None:
    """Left and right wings (Slabs in the x–z plane at height ``y``), each turned up by ``dihedral``."""
    for sign in (1, -1):
        slab = Slab(_planform(root_le, chord, span, sweep, taper, sign < 0), half, axis=1, level=y)
        parts.append((name, Turned(slab, 2, sign * dihedral, (0.0, y, 0.0))))


def _fin(root_le: float, chord: float, height: float, sweep: float, taper: float, y0: float, half: float,
         x: float = 0.0) -> Slab:
    """A vertical fin: a trapezoid in (y, z) rising from ``y0``, extruded along x about ``x``."""
    tip_le = root_le - height * np.tan(sweep)
    pts = ((y0, root_le - chord), (y0 + height, tip_le - taper * chord), (y0 + height, tip_le), (y0, root_le))
    return Slab(tuple((float(a), float(b)) for a, b in pts), half, axis=0, level=x)


def _wing_height(y: float, x: float, dihedral: float) -> float:
    return y + abs(x) * np.tan(dihedral)


def make_airplane(seed: int) -> ProceduralShape:
    r = np.random.default_rng([seed, 4])
    kind = str(r.choice(["jet", "jet", "fighter", "prop"]))
    length = 1.0
    if kind == "jet":
        radius = r.uniform(0.045, 0.075)
        span, sweep, taper = r.uniform(0.42, 0.62), np.radians(r.uniform(15, 38)), r.uniform(0.2, 0.45)
        chord, dihedral = r.uniform(0.16, 0.28), np.radians(r.uniform(2, 7))
    elif kind == "fighter":
        radius = r.uniform(0.04, 0.06)
        span, sweep, taper = r.uniform(0.2, 0.34), np.radians(r.uniform(35, 60)), r.uniform(0.05, 0.3)
        chord, dihedral = r.uniform(0.3, 0.5), np.radians(r.uniform(-5, 3))
    else:
        radius = r.uniform(0.045, 0.07)
        span, sweep, taper = r.uniform(0.45, 0.7), np.radians(r.uniform(0, 8)), r.uniform(0.5, 1.0)
        chord, dihedral = r.uniform(0.12, 0.2), np.radians(r.uniform(0, 6))
    longest = max(length, 2 * span)
    half = max(min_thickness(longest), longest * r.uniform(0.028, 0.04)) / 2
    parts: list[tuple[str, Primitive]] = []

    # Fuselage along z: tail cone (tapering, swept up) | body | nose (round or pointed).
    z_tail, z_body0 = -length / 2, -length / 2 + length * r.uniform(0.18, 0.3)
    z_body1 = length / 2 - length * r.uniform(0.08, 0.2)
    nose = str(r.choice(["round", "pointed"])) if kind != "fighter" else "pointed"
    upsweep = radius * r.uniform(0.2, 0.8)
    parts.append(("fuselage", RoundCone((0.0, 0.0, z_body0), (0.0, 0.0, z_body1), radius, radius)))
    parts.append(("fuselage", RoundCone((0.0, upsweep, z_tail + radius * 0.3), (0.0, 0.0, z_body0),
                                        radius * r.uniform(0.25, 0.45), radius)))
    tip = radius * (r.uniform(0.15, 0.35) if nose == "pointed" else r.uniform(0.6, 0.85))
    parts.append(("fuselage", RoundCone((0.0, 0.0, z_body1), (0.0, -radius * 0.15, length / 2 - tip), radius, tip)))

    # Wings: low, mid or high; the root's leading edge ahead of the middle for jets and props.
    position = str(r.choice(["low", "mid", "high"])) if kind != "jet" else str(r.choice(["low", "low", "mid"]))
    y_w = {"low": -0.55, "mid": 0.0, "high": 0.6}[position] * radius
    root_le = (r.uniform(0.05, 0.2) if kind != "fighter" else r.uniform(-0.05, 0.1)) + chord / 2
    _wing_pair(parts, "wings", root_le, chord, span, sweep, taper, y_w, half, dihedral)

    # Tail: a fin, and a tailplane at its root (conventional) or its tip (T-tail); twin fins on some fighters.
    fin_h = span * r.uniform(0.28, 0.42) if kind != "fighter" else span * r.uniform(0.55, 0.8)
    fin_c = chord * r.uniform(0.55, 0.9) if kind != "fighter" else chord * r.uniform(0.35, 0.5)
    fin_sweep, fin_taper = np.radians(r.uniform(25, 50)), r.uniform(0.3, 0.7)
    fin_le = z_tail + fin_c + length * r.uniform(0.0, 0.04)
    twin = kind == "fighter" and r.random() < 0.4
    tail = "twin" if twin else str(r.choice(["conventional", "conventional", "t-tail"]))
    if kind == "fighter" and tail == "t-tail":
        tail = "conventional"
    y_fin = upsweep * 0.5
    if tail == "twin":
        cant = np.radians(r.uniform(10, 25))
        for sign in (1, -1):
            x_f = sign * radius * 0.6
            parts.append(("tail", Turned(_fin(fin_le, fin_c, fin_h, fin_sweep, fin_taper, y_fin, half, x_f), 2,
                                         -sign * cant, (x_f, y_fin, 0.0))))
    else:
        parts.append(("tail", _fin(fin_le, fin_c, fin_h, fin_sweep, fin_taper, y_fin, half)))
    has_tailplane = kind != "fighter" or r.random() < 0.6
    if has_tailplane:
        tp_span = span * r.uniform(0.28, 0.42) if kind != "fighter" else span * r.uniform(0.5, 0.7)
        tp_chord = fin_c * r.uniform(0.7, 1.0)
        if tail == "t-tail":
            y_tp = y_fin + fin_h - half
            tp_le = fin_le - fin_h * np.tan(fin_sweep)
        else:
            y_tp = upsweep * 0.5
            tp_le = z_tail + tp_chord + length * r.uniform(0.01, 0.05)
        _wing_pair(parts, "tail", tp_le, tp_chord, tp_span, np.radians(r.uniform(15, 40)), r.uniform(0.35, 0.7),
                   y_tp, half, np.radians(r.uniform(0, 6)))

    # Engines.
    if kind == "jet":
        layout = str(r.choice(["wing2", "wing2", "wing4", "rear"]))
        r_e = radius * r.uniform(0.4, 0.6)
        l_e = chord * r.uniform(0.7, 1.0)
        if layout == "rear":
            for sign in (1, -1):
                x_e, z_e = sign * (radius + r_e * 1.2), z_body0 + l_e * 0.2
                y_e = radius * 0.3
                nacelle = RoundCone((x_e, y_e, z_e - l_e / 2), (x_e, y_e, z_e + l_e / 2), r_e * 0.85, r_e)
                parts.append(("engines", nacelle))
                parts.append(("engines", box_from_bounds((min(0.0, x_e), radius * 0.3 - half, z_e - l_e / 4),
                                                         (max(0.0, x_e), radius * 0.3 + half, z_e + l_e / 4))))
        else:
            stations = (0.35,) if layout == "wing2" else (0.3, 0.6)
            for frac in stations:
                for sign in (1, -1):
                    x_e = sign * span * frac
                    y_top = _wing_height(y_w, x_e, dihedral)
                    le = root_le - abs(x_e) * np.tan(sweep)
                    y_e, z_e = y_top - half - r_e * 1.5, le - l_e * 0.25
                    parts.append(("engines", RoundCone((x_e, y_e, z_e - l_e / 2), (x_e, y_e, z_e + l_e / 2),
                                                       r_e * 0.8, r_e)))
                    parts.append(("engines", box_from_bounds((x_e - half, y_e, z_e - l_e * 0.3),
                                                             (x_e + half, y_top, z_e + l_e * 0.2))))
    elif kind == "fighter":
        layout = "fuselage"
        r_i = radius * r.uniform(0.45, 0.65)
        for sign in (1, -1):  # intakes beside the fuselage
            x_i = sign * (radius + r_i * 0.5)
            y_i = -radius * 0.2
            parts.append(("engines", RoundCone((x_i, y_i, z_body0), (x_i, y_i, root_le + chord * 0.1), r_i, r_i * 0.8)))
    else:
        layout = str(r.choice(["nose", "wing2"]))
        blades = int(r.choice([2, 3, 4]))
        blade_t = max(min_thickness(longest), half * 2)
        hubs = [(0.0, 0.0, length / 2 - tip * 0.5)] if layout == "nose" else []
        if layout == "wing2":
            r_e, l_e = radius * r.uniform(0.5, 0.7), chord * r.uniform(1.1, 1.5)
            for sign in (1, -1):
                x_e = sign * span * r.uniform(0.3, 0.4)
                y_e = _wing_height(y_w, x_e, dihedral)
                le = root_le - abs(x_e) * np.tan(sweep)
                z0, z1 = le - l_e * 0.8, le + l_e * 0.2
                parts.append(("engines", RoundCone((x_e, y_e, z0), (x_e, y_e, z1), r_e * 0.6, r_e)))
                hubs.append((x_e, y_e, z1 + r_e * 0.5))
        blade_len = span * r.uniform(0.16, 0.24) if layout == "nose" else span * r.uniform(0.12, 0.18)
        for hub in hubs:
            spinner = (hub[0], hub[1], hub[2] - radius * 0.3)
            parts.append(("engines", RoundCone(spinner, hub, radius * 0.45, radius * 0.15)))
            width = max(min_thickness(longest), blade_len * r.uniform(0.12, 0.2))
            for k in range(blades):
                blade = box_from_bounds((hub[0] - width / 2, hub[1], hub[2] - blade_t / 2),
                                        (hub[0] + width / 2, hub[1] + blade_len, hub[2] + blade_t / 2))
                parts.append(("engines", Turned(blade, 2, 2 * np.pi * k / blades + 0.3, hub)))
    attrs = {"kind": kind, "wing": position, "tail": tail, "engines": layout, "nose": nose,
             "tailplane": has_tailplane}
    return ProceduralShape("airplane", seed, parts, attrs)
