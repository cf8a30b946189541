"""Procedural ``lamp``: floor, table and desk lamps.

Frame: y up, front toward +z. A base (disc, dome, square block or tripod), a stem (straight, bent into an
arc, or an articulated arm of two segments with joints) and a shade (an open or capped cone, a drum or a
dome, or a desk lamp's head) whose mouth faces down or, on desk lamps, down and forward. Parts: ``base``,
``stem``, ``shade``.

Stems and shade walls are sized against the longest side so that after normalisation they are at least
``STEM_VOXELS`` and ``WALL_VOXELS`` voxels of the 64³ grid across: a thinner stem falls apart in the 64³
pyramid with its finest level dropped.
"""

from __future__ import annotations

import numpy as np

from wavediff.models.data.shapes.airplane import min_thickness
from wavediff.models.data.shapes.primitives import (
    Box,
    CappedCone,
    Cylinder,
    Difference,
    Primitive,
    RoundCone,
    Sphere,
    box_from_bounds,
)
from wavediff.models.data.shapes.shape import ProceduralShape

# Measured with scripts/family_gallery.py: stems of 1.6 voxels broke in the 64³ pyramid in 13 of 16 lamps.
STEM_VOXELS = 2.8  # stem diameter
WALL_VOXELS = 2.2  # shade wall


def _shade(style: str, top: np.ndarray, mouth: np.ndarray, r_top: float, r_mouth: float, wall: float,
           capped: bool) -> Primitive:
    """A hollow shade from ``top`` to ``mouth`` (the open end); capped shades are closed at the top."""
    axis = (mouth - top) / np.linalg.norm(mouth - top)
    if style == "dome":
        outer = Sphere(tuple(mouth), r_mouth)
        inner = Sphere(tuple(mouth), r_mouth - wall)
        below = Box(tuple(mouth + axis * r_mouth), (r_mouth, r_mouth, r_mouth))  # the open half
        return Difference(Difference(outer, inner), below) if abs(axis[1]) > 0.99 else Difference(outer, inner)
    length = float(np.linalg.norm(mouth - top))
    slope = (r_mouth - r_top) / length
    lead = wall if capped else length * 0.5  # the cut starts below the cap, or above an open top
    a, b = top + axis * (wall if capped else -lead), mouth + axis * length * 0.5
    ra = r_top - wall + slope * (wall if capped else -lead)
    rb = r_mouth - wall + slope * length * 0.5
    return Difference(CappedCone(tuple(top), tuple(mouth), r_top, r_mouth),
                      CappedCone(tuple(a), tuple(b), max(ra, wall * 0.5), rb))


def make_lamp(seed: int) -> ProceduralShape:
    r = np.random.default_rng([seed, 6])
    kind = str(r.choice(["floor", "table", "desk"]))
    height = {"floor": r.uniform(1.3, 1.8), "table": r.uniform(0.45, 0.75), "desk": r.uniform(0.45, 0.7)}[kind]
    longest = height * (1.4 if kind == "desk" else 1.0)  # an upper bound of the longest side (tests check)
    stem_r = max(min_thickness(longest, STEM_VOXELS) / 2, longest * r.uniform(0.02, 0.03))
    wall = max(min_thickness(longest, WALL_VOXELS), longest * r.uniform(0.03, 0.04))
    parts: list[tuple[str, Primitive]] = []

    # Base.
    base = str(r.choice(["disc", "dome", "square", "tripod"] if kind == "floor" else ["disc", "dome", "square"]))
    base_r = height * (r.uniform(0.12, 0.2) if kind == "floor" else r.uniform(0.18, 0.3))
    base_h = max(wall, height * r.uniform(0.02, 0.05))
    if base == "disc":
        parts.append(("base", Cylinder((0.0, base_h / 2, 0.0), base_r, base_h / 2, axis=1)))
    elif base == "dome":
        top_r = base_r * r.uniform(0.2, 0.4)
        parts.append(("base", CappedCone((0.0, 0.0, 0.0), (0.0, base_h * 2.5, 0.0), base_r, top_r)))
        base_h *= 2.5
    elif base == "square":
        side = base_r * 0.85
        parts.append(("base", box_from_bounds((-side, 0.0, -side), (side, base_h, side), base_h * 0.3)))
    else:  # tripod: three splayed legs meeting below the stem
        hub = np.array([0.0, height * r.uniform(0.2, 0.35), 0.0])
        for k in range(3):
            ang = 2 * np.pi * k / 3 + np.pi / 2
            foot = np.array([np.cos(ang) * base_r * 1.3, stem_r, np.sin(ang) * base_r * 1.3])
            parts.append(("base", RoundCone(tuple(foot), tuple(hub), stem_r, stem_r)))
        base_h = float(hub[1])

    # Stem and shade.
    shade = str(r.choice(["cone", "cone", "drum", "dome"]))
    capped = bool(r.random() < 0.5)
    stem = "articulated" if kind == "desk" else str(r.choice(["straight", "straight", "arc"] if kind == "floor"
                                                            else ["straight"]))
    if kind == "desk":
        joint = np.array([0.0, height * r.uniform(0.45, 0.6), -base_r * r.uniform(0.0, 0.5)])
        elbow_r = stem_r * 1.6
        reach = height * r.uniform(0.3, 0.45)
        tip = joint + np.array([0.0, height * r.uniform(0.15, 0.3), reach])
        foot = np.array([0.0, base_h, 0.0])
        parts.append(("stem", RoundCone(tuple(foot), tuple(joint), stem_r, stem_r)))
        parts.append(("stem", Sphere(tuple(joint), elbow_r)))
        parts.append(("stem", RoundCone(tuple(joint), tuple(tip), stem_r, stem_r)))
        parts.append(("stem", Sphere(tuple(tip), elbow_r)))
        aim = np.array([0.0, -1.0, r.uniform(0.3, 0.9)])
        aim /= np.linalg.norm(aim)
        head_len = height * r.uniform(0.15, 0.25)
        r_top, r_mouth = head_len * r.uniform(0.15, 0.3), head_len * r.uniform(0.5, 0.8)
        top, mouth = tip + aim * elbow_r * 0.5, tip + aim * (head_len + elbow_r * 0.5)
        if shade == "drum":
            r_top = r_mouth
        parts.append(("shade", _shade("cone" if shade == "dome" else shade, top, mouth, r_top, r_mouth, wall, True)))
    else:
        shade_h = height * (r.uniform(0.12, 0.2) if kind == "floor" else r.uniform(0.3, 0.45))
        r_mouth = min(height * 0.3, shade_h * r.uniform(0.8, 1.3)) if kind != "floor" else shade_h * r.uniform(0.8, 1.5)
        r_top = {"cone": r_mouth * r.uniform(0.4, 0.75), "drum": r_mouth, "dome": r_mouth}[shade]
        top_y = height
        if stem == "arc":  # an arc over to one side, the shade hanging from its end
            reach = height * r.uniform(0.25, 0.4)
            pts = [np.array([np.sin(a) * reach, base_h + (height - base_h) * (0.55 + 0.45 * np.sin(a * 1.1)), 0.0])
                   for a in np.linspace(0.0, np.pi / 2, 5)]
            pts[0] = np.array([0.0, base_h, 0.0])
            for p, q in zip(pts[:-1], pts[1:], strict=True):
                parts.append(("stem", RoundCone(tuple(p), tuple(q), stem_r, stem_r)))
            hang = pts[-1]
            top = hang - np.array([0.0, stem_r, 0.0])
            parts.append(("stem", RoundCone(tuple(hang), tuple(top), stem_r, stem_r)))
            capped = True
        else:
            top = np.array([0.0, top_y, 0.0])
            shade_r_here = r_top if shade != "dome" else r_mouth
            stem_top = top - np.array([0.0, shade_h * (0.3 if capped or shade == "dome" else 0.6), 0.0])
            reach_top = capped or shade == "dome"
            parts.append(("stem", RoundCone((0.0, base_h, 0.0), tuple(top if reach_top else stem_top), stem_r, stem_r)))
            if not capped and shade != "dome":  # spokes from the stem to the open shade's rim
                for k in range(3):
                    ang = 2 * np.pi * k / 3
                    spoke = shade_r_here - wall
                    rim = top + np.array([np.cos(ang) * spoke, -wall, np.sin(ang) * spoke])
                    parts.append(("shade", RoundCone(tuple(stem_top), tuple(rim), stem_r, stem_r)))
        if shade == "dome":
            mouth = top - np.array([0.0, r_mouth, 0.0])
            parts.append(("shade", _shade("dome", top, mouth, r_mouth, r_mouth, wall, True)))
        else:
            mouth = top - np.array([0.0, shade_h, 0.0])
            parts.append(("shade", _shade(shade, top, mouth, r_top, r_mouth, wall, capped)))
    attrs = {"kind": kind, "base": base, "stem": stem, "shade": shade, "capped": capped}
    return ProceduralShape("lamp", seed, parts, attrs)
