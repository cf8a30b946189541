#!/usr/bin/env python3
"""Do real meshes come back recognisably from an invert job? Each result against every input of its set.

    .venv/bin/python benchmarks/bench_invert_recognise.py --model lamp --meshes '*lamp*' [--dir FOLDER]
        [--points 2048] [--visible-res 256] [--json OUT]

A private redis-server, the API and one worker of ``--model``; each mesh of ``--dir`` (default
``../shared/meshes/furniture``) matching the globs is uploaded with no options (the defaults users get) and
its GLB downloaded through the SDK. Every result and every input is then put in its own bounding box
(centred, longest side 1.8), as two shapes are compared whatever frame either came in, and sampled with
``--points`` surface points. A result is *recognised* when it is nearer (Chamfer distance) its own input
than any other input of the set; files of one geometry (identical surface samples, such as a model in two
materials) are one input for this, since no inversion can tell them apart. Printed per mesh: CD ×10³ to its
own input, the nearest other input and its CD, the job's seconds. CD is in the jobs' units (longest side
1.8); the summary also gives it with each shape in the unit box (longest side 1, so ÷ 1.8² = 3.24).
With ``--visible-res N`` each input is its visible surface (the zero level set of
its TSDF at N³, without the faces hidden inside the solid that no SDF can show), as the 20-chair target of
docs/inversion_real.md is scored.

``--floors`` also scores, per input and in the same measure, what no inversion can beat: a second sample of
the input itself (what ``--points``-point sampling alone costs) and the model's own representation of it (its
TSDF on the model's grid, inside as the model's uploads, through the exact pyramid with the finest detail
dropped, at the zero level set), so a target can be read against what the representation allows.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from furniture import FURNITURE, matching, visible_mesh
from service_stack import api_stack, worker

from wavediff.client import Client
from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.representation.mesh_io import load_normalized, normalize_mesh

UNIT_BOX = 1.8**2  # CD scales with the square of size: longest side 1.8 (the jobs') → 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="NAME (bundled) or PATH")
    ap.add_argument("--meshes", required=True, help="comma-separated globs, case-insensitive")
    ap.add_argument("--dir", type=Path, default=FURNITURE, help="the folder of meshes")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--visible-res", type=int, default=0,
                    help="score against each input's visible surface, its TSDF's zero level set at this grid")
    ap.add_argument("--floors", action="store_true",
                    help="also score each input's second sample and the model's representation of it")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    meshes = matching(args.meshes, args.dir)
    if len(meshes) < 2:
        raise SystemExit(f"{args.meshes!r} matches {len(meshes)} meshes in {args.dir}: recognition needs two")
    loaded = [load_normalized(p) for p in meshes]
    represented = representation_samples(args.model, loaded, args.points) if args.floors else None
    if args.visible_res:
        loaded = [normalize_mesh(visible_mesh(m, args.visible_res)) for m in loaded]
    inputs = [sample_surface(m, args.points, seed=0) for m in loaded]
    floors = None if represented is None else [
        {"sampling_floor_x1e3": 1e3 * float(chamfer_distance(sample_surface(m, args.points, seed=1), x)),
         "representation_x1e3": 1e3 * float(chamfer_distance(r, x))}
        for m, r, x in zip(loaded, represented, inputs, strict=True)]
    results, seconds = [], []
    with tempfile.TemporaryDirectory(prefix="wavediff-bench-") as tmp, api_stack() as (redis_url, api_url, _), \
            worker(redis_url, args.model, ["--log-level", "warning"], Path(tmp) / "worker.log"), \
            Client(api_url, timeout=60, model=Path(args.model).name) as c:
        for path in meshes:
            t0 = time.perf_counter()
            job = c.invert(path)
            info = job.wait(timeout=900, progress=False, poll_interval=0.05)
            seconds.append(time.perf_counter() - t0)
            if info.status.value != "succeeded":
                raise SystemExit(f"{path.name}: job {info.status.value}: {info.error}")
            results.append(sample_surface(normalize_mesh(job.mesh()), args.points, seed=1))
            print(f"  {path.name}: {seconds[-1]:.1f} s", flush=True)
    cd = np.array([[chamfer_distance(r, x) for x in inputs] for r in results]) * 1e3
    rows = []
    for i, path in enumerate(meshes):
        twins = [j for j in range(len(meshes)) if j != i and np.array_equal(inputs[i], inputs[j])]
        others = [j for j in range(len(meshes)) if j != i and j not in twins]
        nearest_other = min(others, key=lambda j: cd[i, j])
        rows.append({"mesh": path.name, "own_cd_x1e3": float(cd[i, i]), "nearest_other": meshes[nearest_other].name,
                     "nearest_other_cd_x1e3": float(cd[i, nearest_other]),
                     "same_geometry": [meshes[j].name for j in twins],
                     "recognised": bool(cd[i, i] < cd[i, nearest_other]), "seconds": seconds[i],
                     **(floors[i] if floors else {})})
        r = rows[-1]
        print(f"{path.name:40s} own {r['own_cd_x1e3']:6.2f}   nearest other {r['nearest_other_cd_x1e3']:6.2f} "
              f"({r['nearest_other']}){'' if r['recognised'] else '   NOT RECOGNISED'}"
              f"{'   same geometry as ' + ', '.join(r['same_geometry']) if twins else ''}"
              + (f"   floors: sampling {r['sampling_floor_x1e3']:.2f}, representation {r['representation_x1e3']:.2f}"
                 if floors else ""))
    own = [r["own_cd_x1e3"] for r in rows]
    report = {"model": args.model, "meshes": args.meshes, "points": args.points, "visible_res": args.visible_res,
              "recognised": sum(r["recognised"] for r in rows), "of": len(rows),
              "own_cd_x1e3_mean": statistics.mean(own), "own_cd_x1e3_worst": max(own),
              "own_cd_unit_box_x1e3_mean": statistics.mean(own) / UNIT_BOX,
              "own_cd_unit_box_x1e3_worst": max(own) / UNIT_BOX,
              "median_s": statistics.median(seconds), "rows": rows}
    if floors:
        for key in ("sampling_floor_x1e3", "representation_x1e3"):
            values = [f[key] for f in floors]
            report[key.replace("_x1e3", "_unit_box_x1e3_mean")] = statistics.mean(values) / UNIT_BOX
            report[key.replace("_x1e3", "_unit_box_x1e3_worst")] = max(values) / UNIT_BOX
    print(f"\n{report['recognised']} of {report['of']} nearer their own input than any other; own CD×10³ mean "
          f"{report['own_cd_x1e3_mean']:.2f}, worst {report['own_cd_x1e3_worst']:.2f} (unit box: "
          f"{report['own_cd_unit_box_x1e3_mean']:.3f}, {report['own_cd_unit_box_x1e3_worst']:.3f}); "
          f"median {report['median_s']:.1f} s per job")
    if floors:
        print(f"floors (unit box, mean / worst): sampling {report['sampling_floor_unit_box_x1e3_mean']:.3f} / "
              f"{report['sampling_floor_unit_box_x1e3_worst']:.3f}, representation "
              f"{report['representation_unit_box_x1e3_mean']:.3f} / {report['representation_unit_box_x1e3_worst']:.3f}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


def representation_samples(model: str, meshes: list, n_points: int) -> list[np.ndarray]:
    """Surface samples (seed 1) of each normalised mesh as the model represents it at best: its upload TSDF
    (inside as the model's ``upload_interior``) through the exact pyramid with the finest detail dropped
    (``bench_invert_real.pyramid``), meshed at the zero level set and put in its own bounding box like the
    results. Only the model's config is read: no network is involved."""
    from bench_invert_real import pyramid

    from wavediff.models.config import Preset
    from wavediff.models.representation.meshing import volume_to_mesh
    from wavediff.models.representation.tsdf import compute_tsdf
    from wavediff.worker.runner import model_folder

    p = Preset.load(model_folder(model) / "config.json")
    return [sample_surface(normalize_mesh(volume_to_mesh(
                pyramid(p, mesh, compute_tsdf(mesh, p.resolution, p.clip, p.upload_interior))[1])), n_points, seed=1)
            for mesh in meshes]


if __name__ == "__main__":
    main()
