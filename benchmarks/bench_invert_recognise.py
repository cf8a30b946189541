#!/usr/bin/env python3
"""Do real meshes come back recognisably from an invert job? Each result against every input of its set.

    .venv/bin/python benchmarks/bench_invert_recognise.py --model lamp --meshes '*lamp*' [--dir FOLDER]
        [--points 2048] [--json OUT]

A private redis-server, the API and one worker of ``--model``; each mesh of ``--dir`` (default
``../shared/meshes/furniture``) matching the globs is uploaded with no options (the defaults users get) and
its GLB downloaded through the SDK. Every result and every input is then put in its own bounding box
(centred, longest side 1.8), as two shapes are compared whatever frame either came in, and sampled with
``--points`` surface points. A result is *recognised* when it is nearer (Chamfer distance) its own input
than any other input of the set. Printed per mesh: CD ×10³ to its own input, the nearest other input and
its CD, the job's seconds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from furniture import FURNITURE, matching
from service_stack import api_stack, worker

from wavediff.client import Client
from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.representation.mesh_io import load_normalized, normalize_mesh


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="NAME (bundled) or PATH")
    ap.add_argument("--meshes", required=True, help="comma-separated globs, case-insensitive")
    ap.add_argument("--dir", type=Path, default=FURNITURE, help="the folder of meshes")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    meshes = matching(args.meshes, args.dir)
    if len(meshes) < 2:
        raise SystemExit(f"{args.meshes!r} matches {len(meshes)} meshes in {args.dir}: recognition needs two")
    inputs = [sample_surface(load_normalized(p), args.points, seed=0) for p in meshes]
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
        others = [j for j in range(len(meshes)) if j != i]
        nearest_other = min(others, key=lambda j: cd[i, j])
        rows.append({"mesh": path.name, "own_cd_x1e3": float(cd[i, i]), "nearest_other": meshes[nearest_other].name,
                     "nearest_other_cd_x1e3": float(cd[i, nearest_other]),
                     "recognised": bool(cd[i, i] < cd[i, nearest_other]), "seconds": seconds[i]})
        r = rows[-1]
        print(f"{path.name:40s} own {r['own_cd_x1e3']:6.2f}   nearest other {r['nearest_other_cd_x1e3']:6.2f} "
              f"({r['nearest_other']}){'' if r['recognised'] else '   NOT RECOGNISED'}")
    own = [r["own_cd_x1e3"] for r in rows]
    report = {"model": args.model, "meshes": args.meshes, "points": args.points,
              "recognised": sum(r["recognised"] for r in rows), "of": len(rows),
              "own_cd_x1e3_mean": statistics.mean(own), "own_cd_x1e3_worst": max(own),
              "median_s": statistics.median(seconds), "rows": rows}
    print(f"\n{report['recognised']} of {report['of']} nearer their own input than any other; own CD×10³ mean "
          f"{report['own_cd_x1e3_mean']:.2f}, worst {report['own_cd_x1e3_worst']:.2f}; "
          f"median {report['median_s']:.1f} s per job")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
