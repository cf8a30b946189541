"""The shared real meshes the benchmarks measure on, picked by comma-separated, case-insensitive globs."""

from __future__ import annotations

import fnmatch
from pathlib import Path

FURNITURE = Path(__file__).resolve().parents[1].parent / "shared" / "meshes" / "furniture"


def matching(globs: str, folder: Path = FURNITURE) -> list[Path]:
    """The files of ``folder`` whose names match any of ``globs`` ("*chair*,kenney_table*"), sorted."""
    pats = [g for g in globs.lower().split(",") if g]
    return sorted(p for p in folder.iterdir() if any(fnmatch.fnmatch(p.name.lower(), g) for g in pats))
