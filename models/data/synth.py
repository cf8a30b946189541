"""Write procedural families to disk: GLB meshes, optional TSDFs, and part layouts (layout.json)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wavediff.models.data.shapes import make_shape
from wavediff.models.representation.mesh_io import export_mesh
from wavediff.models.representation.meshing import volume_to_mesh


def shape_id(family: str, seed: int) -> str:
    return f"{family}_{seed:06d}"


def write_family(family: str, out_dir: Path | str, n: int, seed: int = 0, resolution: int = 128,
                 mesh: bool = True, tsdf: bool = False) -> int:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    layout: dict[str, dict] = {}
    for s in tqdm(range(seed, seed + n), desc=f"synth {family}", unit="shape"):
        shape = make_shape(family, s)
        sid = shape_id(family, s)
        volume = shape.tsdf(resolution)
        if tsdf:
            np.save(out / f"{sid}.npy", volume)
        if mesh:
            (out / f"{sid}.glb").write_bytes(export_mesh(volume_to_mesh(volume), "glb"))
        layout[sid] = {"family": family, "seed": s, "attributes": shape.attributes, "parts": shape.part_boxes()}
    (out / "layout.json").write_text(json.dumps(layout, indent=1))
    return n
