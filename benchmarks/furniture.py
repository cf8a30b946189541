"""The shared real meshes the benchmarks measure on, picked by comma-separated, case-insensitive globs, and
their visible surfaces."""

from __future__ import annotations

import fnmatch
from pathlib import Path

FURNITURE = Path(__file__).resolve().parents[1].parent / "shared" / "meshes" / "furniture"


def matching(globs: str, folder: Path = FURNITURE) -> list[Path]:
    """The files of ``folder`` whose names match any of ``globs`` ("*chair*,kenney_table*"), sorted."""
    pats = [g for g in globs.lower().split(",") if g]
    return sorted(p for p in folder.iterdir() if any(fnmatch.fnmatch(p.name.lower(), g) for g in pats))


def visible_mesh(mesh, res: int = 256):
    """The zero level set of the mesh's TSDF at ``res``³: the surface any signed distance field of it can show
    (game assets often hide faces inside the solid, a cushion sunk into its frame, which no SDF represents)."""
    from wavediff.models.representation.meshing import volume_to_mesh
    from wavediff.models.representation.tsdf import compute_tsdf

    return volume_to_mesh(compute_tsdf(mesh, res, 0.1))
