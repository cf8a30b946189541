"""Hard uploads through the model pipeline: each hard variant next to its closed original (issue 37 §1).

    .venv/bin/python benchmarks/bench_hard_uploads.py [--chairs kenney_chair.glb,...] [--tables kenney_table.glb,...]
        [--variants holes,open_side,single_sided,double_sided,floating] [--generated sheet_metal_chair,...]
        [--precision fp32]
        [--threads 2] [--visible-res 256] [--points 16384] [--shell 1.0] [--steps SPEC] [--shells 0.5,1.0]
        [--json PATH]

The cases are ``models/data/hardset.py``'s: each variant of each shared real chair (inverted through
``models/weights/chair``) and table (``models/weights/table``), and the generated sheet-metal chair, thin-rod chair
and interpenetrating table beside their closed originals. Each is converted as an upload is (``upload``:
``volume_of_mesh`` at the model's grid) and inverted as an invert job at the service's defaults is (the contract's
DDIM inversion, ``bench_invert_real.SERVICE_STEPS``, sampling back, the model's ``invert_mesh_upsample``; no
refinement; ``--steps`` sets another). Columns, CD×10³ with ``--points`` surface points (``bench_invert_real.cd_x1e3``):

- ``vs_original``: the inversion against the closed original's visible surface (the zero level set of its TSDF at
  ``--visible-res``³: what the uploader meant), for the original and for each variant;
- ``vs_input``: the inversion against the variant's own visible surface (its TSDF's zero level set, the same
  function: a single-sided plane is a plate half a 256³ voxel thick);
- ``job_cd``: the job's own CD (2048 points against the upload's surface), and ``s``: seconds of the inversion.

``--shell`` sets ``compute_tsdf``'s shell (half-thickness in voxels of the solid given to surface with no inside)
for the uploads; the visible surfaces keep the default. ``--shells 0.5,1.0`` instead compares thicknesses without
inverting (:func:`shell_sweep`: the upload through the exact pyramid and through the model's detail predictor).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import bench_invert_real
import torch
from bench_invert_real import FURNITURE, SERVICE_STEPS, cd_x1e3, ceilings, parse_steps, pyramid, visible_surface

from wavediff.models.data import hardset
from wavediff.models.inference.inversion import invert
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation import tsdf
from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.upload import volume_of_mesh

REPO = Path(__file__).resolve().parents[1]
CHAIRS = "kenney_chair.glb,kenney_chairCushion.glb,kenney_chairDesk.glb,kaykit_chair_a.glb,kaykit_armchair.glb"
TABLES = "kenney_table.glb,kaykit_table_medium.glb,kenney_tableCoffee.glb"


def invert_case(pipe: Pipeline, mesh, shell: float | None, steps: str = SERVICE_STEPS) -> tuple[object, float, float]:
    """The mesh as an upload at the model's grid (with ``shell``; None: the default), inverted as an invert job
    with ``steps`` (``bench_invert_real.parse_steps``; by default the service's): (mesh, job CD×10³, seconds of the
    upload's conversion and the inversion)."""
    (spec,) = parse_steps(steps)
    spec.apply(pipe)
    p = pipe.preset
    saved = tsdf.SHELL
    tsdf.SHELL = saved if shell is None else shell
    try:
        t0 = time.perf_counter()
        job_input = volume_of_mesh(mesh, p.resolution, p.clip, p.upload_interior)
        res = invert(pipe, job_input, steps=spec.steps, refine_steps=0, fixed_point=spec.fixed_point)
    finally:
        tsdf.SHELL = saved
    return res.mesh, 1e3 * res.chamfer, time.perf_counter() - t0


def shell_sweep(pipes: dict[str, Pipeline], todo: list, shells: list[float], visible_res: int) -> list[dict]:
    """For each hard case and shell thickness, what the model can make of the upload without inverting it:
    ``representation`` (its TSDF through the exact pyramid, the finest detail dropped) and ``decoder`` (its own
    coarse volume through the model's detail predictor), CD×10³ against the case's own visible surface."""
    rows = []
    for source, variant, mesh, _, model in todo:
        if variant == "closed":
            continue  # no loose surface: the shell changes nothing
        pipe = pipes[model]
        p = pipe.preset
        own = visible_surface(mesh, visible_res)[0]
        row: dict = {"source": source, "variant": variant, "model": model}
        for shell in shells:
            pyr, exact = pyramid(p, mesh, tsdf.compute_tsdf(mesh, p.resolution, p.clip, p.upload_interior, shell))
            cd = ceilings(pipe, mesh, pyr, exact, None, own)
            row[f"representation@{shell}"] = cd["representation_visible"]
            row[f"decoder@{shell}"] = cd["decoder_visible"]
        rows.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    print("\n| mesh | variant | " + " | ".join(f"decoder @ {s}" for s in shells) + " |")
    print("|---|---|" + "---:|" * len(shells))
    for r in rows:
        print(f"| {r['source']} | {r['variant']} | " + " | ".join(f"{r[f'decoder@{s}']:.2f}" for s in shells) + " |")
    for stat, fn in (("mean", statistics.mean), ("worst", max)):
        print(f"| **{stat}** | | " + " | ".join(f"{fn(r[f'decoder@{s}'] for r in rows):.2f}" for s in shells) + " |")
    return rows


def cases(names: str, variants: list[str], model: str) -> list[tuple[str, str, object, object, str]]:
    """(source, variant, hard mesh, closed original, model) for each shared mesh and variant, originals first."""
    out = []
    for name in filter(None, names.split(",")):
        path = FURNITURE / name
        if not path.is_file():
            print(f"{name}: missing, skipped")
            continue
        closed = load_normalized(path.read_bytes(), file_type=path.suffix[1:])
        out.append((name, "closed", closed, closed, model))
        out += [(name, v, hardset.VARIANTS[v](closed), closed, model) for v in variants]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--chairs", default=CHAIRS)
    ap.add_argument("--tables", default=TABLES)
    ap.add_argument("--variants", default=",".join(hardset.VARIANTS))
    ap.add_argument("--generated", default=",".join(hardset.GENERATED),
                    help="Comma-separated generated cases (hardset.GENERATED); '' for none.")
    ap.add_argument("--precision", default="fp32")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--visible-res", type=int, default=256)
    ap.add_argument("--points", type=int, default=16384)
    ap.add_argument("--shell", type=float, default=None, help="compute_tsdf's shell for the uploads (voxels).")
    ap.add_argument("--steps", default=SERVICE_STEPS, help="One inversion, as bench_invert_real's --steps.")
    ap.add_argument("--shells", default=None,
                    help="Instead of inverting, compare these shell thicknesses (voxels) through the representation "
                         "and the model's detail predictor (shell_sweep).")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    bench_invert_real.POINTS = args.points
    pipes = {m: Pipeline.load(REPO / "models" / "weights" / m, precision=args.precision) for m in ("chair", "table")}
    variants = [v for v in args.variants.split(",") if v]
    todo = cases(args.chairs, variants, "chair") + cases(args.tables, variants, "table")
    for name in filter(None, args.generated.split(",")):
        hard, closed, model = hardset.GENERATED[name]
        original = closed()
        todo += [(name, "closed", original, original, model), (name, "hard", hard(), original, model)]
    tsdf.warm_up()
    if args.shells:
        shells = [float(x) for x in args.shells.split(",")]
        rows = shell_sweep(pipes, todo, shells, args.visible_res)
        if args.json:
            args.json.write_text(json.dumps({"shells": shells, "visible_res": args.visible_res, "points": args.points,
                                             "rows": rows}, indent=1))
        return
    rows, visible = [], {}
    for source, variant, mesh, closed, model in todo:
        if source not in visible:
            visible[source] = visible_surface(closed, args.visible_res)[0]
        own = visible[source] if variant == "closed" else visible_surface(mesh, args.visible_res)[0]
        out, job_cd, seconds = invert_case(pipes[model], mesh, args.shell, args.steps)
        row = {"source": source, "variant": variant, "model": model, "faces": len(mesh.faces),
               "vs_original": cd_x1e3(visible[source], out), "vs_input": cd_x1e3(own, out), "job_cd": job_cd,
               "s": seconds}
        rows.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    print("\n| mesh | model | variant | faces | CD×10³ vs original | CD×10³ vs input | job CD×10³ | s |")
    print("|---|---|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['source']} | {r['model']} | {r['variant']} | {r['faces']} | {r['vs_original']:.2f} | "
              f"{r['vs_input']:.2f} | {r['job_cd']:.2f} | {r['s']:.1f} |")
    by_variant: dict[str, list[dict]] = {}
    for r in rows:
        by_variant.setdefault(r["variant"], []).append(r)
    print("\n| variant | n | vs original mean / worst | vs input mean / worst |")
    print("|---|---:|---:|---:|")
    for v, rs in by_variant.items():
        a, b = [r["vs_original"] for r in rs], [r["vs_input"] for r in rs]
        print(f"| {v} | {len(rs)} | {statistics.mean(a):.2f} / {max(a):.2f} | "
              f"{statistics.mean(b):.2f} / {max(b):.2f} |")
    if args.json:
        args.json.write_text(json.dumps({"precision": args.precision, "threads": args.threads, "points": args.points,
                                         "visible_res": args.visible_res, "shell": args.shell,
                                         "steps": args.steps, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
