"""How faithfully a model inverts real meshes, and where the error comes from, per mesh.

    .venv/bin/python benchmarks/bench_invert_real.py [--model PATH] [--meshes '*chair*'] [--steps 50,200]
        [--threads 2] [--json docs/invert_real_chair.json]

For each mesh of ``../shared/meshes/furniture`` matching the glob, the Chamfer distance to the (normalised)
input, in the invert job's own units (2048 surface points each, CD ×10³), of:

- **representation**: the mesh's TSDF at the model's grid through the exact pyramid with the finest detail
  dropped, as the model represents shapes; no network involved. The floor for every row below;
- **decoder**: the mesh's own coarse volume C through the detail predictor and the inverse pyramid;
- **inverted, DDIM k**: the invert job (code = Enc(C), x_T by DDIM inversion in k steps, DDIM sampling back
  in k steps, refine_steps 0): k = 50 is the service's default; more steps make the inversion more exact.

with the seconds of each inversion in this process (the service adds upload, queueing and GLB encoding).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.inference.inversion import invert
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation import wavelet
from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf

REPO = Path(__file__).resolve().parents[1]
FURNITURE = REPO.parent / "shared" / "meshes" / "furniture"


def cd_x1e3(a, b) -> float:
    return 1e3 * float(chamfer_distance(sample_surface(a, 2048, seed=0), sample_surface(b, 2048, seed=0)))


def ceilings(pipe: Pipeline, mesh) -> dict[str, float]:
    """CD of the representation alone and of the decoder on the mesh's own C."""
    p = pipe.preset
    tsdf = torch.from_numpy(compute_tsdf(mesh, p.resolution, p.clip))[None, None]
    pyr = wavelet.decompose(tsdf, p.levels, p.wavelet)
    kept = {p.levels - 1: pyr.details[p.levels - 1]}  # the level the detail predictor makes; finer ones dropped
    exact = wavelet.reconstruct(pyr.coarse, kept, p.sizes, p.wavelet)[0, 0].numpy()
    decoded = pipe.decode(pyr.coarse * p.coarse_scale)[0]
    return {"representation": cd_x1e3(mesh, volume_to_mesh(exact)), "decoder": cd_x1e3(mesh, volume_to_mesh(decoded))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--meshes", default="*chair*")
    ap.add_argument("--steps", default="50,200", help="DDIM step counts of the inversion rows.")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    pipe = Pipeline.load(args.model)
    paths = sorted(FURNITURE.glob(args.meshes))
    if not paths:
        raise SystemExit(f"no meshes match {args.meshes!r} in {FURNITURE}")
    steps = [int(s) for s in args.steps.split(",")]
    invert(pipe, paths[0].read_bytes(), file_type=paths[0].suffix[1:], steps=steps[0], refine_steps=0)  # warm-up
    rows = []
    for path in paths:
        mesh = load_normalized(path.read_bytes(), file_type=path.suffix[1:])
        row: dict = {"mesh": path.name, **ceilings(pipe, mesh)}
        for k in steps:
            t0 = time.perf_counter()
            res = invert(pipe, mesh, steps=k, refine_steps=0)
            row[f"ddim{k}"], row[f"ddim{k}_s"] = 1e3 * res.chamfer, time.perf_counter() - t0
        rows.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    cols = ["representation", "decoder", *[f"ddim{k}" for k in steps]]
    summary = {c: {"mean": statistics.mean(r[c] for r in rows), "median": statistics.median(r[c] for r in rows),
                   "worst": max(r[c] for r in rows)} for c in cols}
    print("\n| mesh | " + " | ".join(cols) + " | " + " | ".join(f"s (DDIM {k})" for k in steps) + " |")
    print("|---" * (1 + len(cols) + len(steps)) + "|")
    for r in rows:
        print(f"| {r['mesh']} | " + " | ".join(f"{r[c]:.2f}" for c in cols) + " | "
              + " | ".join(f"{r[f'ddim{k}_s']:.1f}" for k in steps) + " |")
    for stat in ("mean", "median", "worst"):
        print(f"| **{stat}** | " + " | ".join(f"{summary[c][stat]:.2f}" for c in cols) + " |" + " |" * len(steps))
    if args.json:
        args.json.write_text(json.dumps({"model": pipe.name, "version": pipe.preset.version,
                                         "precision": pipe.precision, "threads": args.threads,
                                         "rows": rows, "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
