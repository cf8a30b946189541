"""Does a generated shape hold together? Connected components of a mesh, counted two ways.

A chair whose leg floats beside the seat is one of the first flaws people see, and MMD/COV/1-NNA barely
register it (a floating leg is close to where a leg should be). Components are face sets joined by shared
edges (``trimesh``'s face adjacency over merged vertices), so two pieces that only touch at a vertex count
as two. The looser count ignores pieces under ``min_area`` of the mesh's surface area (marching-cubes
specks from the TSDF's noise floor), so the two numbers separate "a part broke off" from "dust".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from wavediff.models.representation.meshing import face_components


@dataclass(frozen=True)
class Components:
    count: int  # every edge-connected piece
    significant: int  # pieces holding at least ``min_area`` of the surface
    largest_area_fraction: float


def components(mesh: trimesh.Trimesh, min_area: float = 0.01) -> Components:
    """Edge-connected components of ``mesh``; ``min_area`` is a fraction of the total surface area."""
    if len(mesh.faces) == 0:
        return Components(0, 0, 0.0)
    areas = np.bincount(face_components(mesh), weights=mesh.area_faces)
    fractions = areas / max(areas.sum(), 1e-12)
    return Components(int(len(areas)), int((fractions >= min_area).sum()), float(fractions.max()))


def one_piece_fractions(meshes: list[trimesh.Trimesh], min_area: float = 0.01) -> dict[str, float]:
    """Share of ``meshes`` that are one piece, strictly and ignoring pieces under ``min_area``."""
    stats = [components(m, min_area) for m in meshes]
    n = max(len(stats), 1)
    return {"one_piece": sum(s.count == 1 for s in stats) / n,
            f"one_piece_ignoring_{min_area:g}": sum(s.significant == 1 for s in stats) / n}
