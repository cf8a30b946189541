"""The paper's compactness experiment as a function: keep C and the K coarsest details, measure loss."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
import trimesh

from wavediff.models.errors import EmptySurface
from wavediff.models.representation import wavelet
from wavediff.models.representation.frame import load_in_model_frame
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf


def roundtrip(
    mesh_path: Path | str, resolution: int = 256, levels: int = 3, detail_levels: int = 1, up: str = "+y"
) -> tuple[dict, trimesh.Trimesh | None]:
    """Return (report, reconstructed mesh). ``detail_levels`` counts from the coarsest detail D_{J-1};
    ``up``: the file's up axis, turned to +y before normalising (:mod:`~wavediff.models.representation.frame`)."""
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    mesh, _ = load_in_model_frame(mesh_path, up=up)
    t["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sdf = compute_tsdf(mesh, resolution)
    t["tsdf"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    with torch.no_grad():
        x = torch.from_numpy(sdf)[None, None]
        pyr = wavelet.decompose(x, levels)
        keep = {j: pyr.details[j] for j in range(levels - detail_levels, levels) if j >= 0}
        t["decompose"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        rec = wavelet.reconstruct(pyr.coarse, keep, pyr.sizes)[0, 0].numpy()
    t["reconstruct"] = time.perf_counter() - t0
    sizes = pyr.sizes
    total = sizes[-1] ** 3 + sum(s ** 3 for s in sizes[:-1])
    kept = sizes[-1] ** 3 + sum(sizes[j] ** 3 for j in keep)
    inside_a, inside_b = sdf < 0, rec < 0
    union = np.logical_or(inside_a, inside_b).sum()
    report: dict = {
        "mesh": str(mesh_path),
        "resolution": resolution,
        "levels": levels,
        "detail_levels": len(keep),
        "sizes": sizes,
        "kept_fraction": kept / total,
        "rel_l1_change": float(np.abs(rec - sdf).sum() / np.abs(sdf).sum()),
        "iou": float(np.logical_and(inside_a, inside_b).sum() / union) if union else 1.0,
    }
    t0 = time.perf_counter()
    try:
        rec_mesh = volume_to_mesh(rec)
    except EmptySurface:
        rec_mesh = None
        report["mesh_error"] = "reconstruction has no surface"
    t["mesh"] = time.perf_counter() - t0
    report["seconds"] = {k: round(v, 4) for k, v in t.items()}
    return report, rec_mesh
