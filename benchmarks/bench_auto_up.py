#!/usr/bin/env python3
"""How often ``up='auto'`` finds a real mesh's up axis, and what it costs next to an invert job.

    .venv/bin/python benchmarks/bench_auto_up.py [--model models/weights/chair] [--meshes '*chair*']
        [--draws 16] [--json OUT]

Each mesh of ``../shared/meshes/furniture`` matching the globs (y up, as glTF files are) is turned so that
each of the six ups is the right answer in turn (the upload a z-up exporter, or a mesh lying on its back,
would give), and ``models.inference.orientation.score_ups`` picks one of the six candidates for it. Prints the
share picked right, per true up and in all, the margin of the right candidate over the best wrong one, and
the time of the choice beside the TSDF it starts from (an invert job's own first stage).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from furniture import matching

from wavediff.models.inference.orientation import rotate_volume, score_ups
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation.frame import UP_ROTATIONS
from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.tsdf import compute_tsdf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--meshes", default="*chair*", help="comma-separated globs")
    ap.add_argument("--draws", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    pipe = Pipeline.load(args.model)
    paths = matching(args.meshes)
    p = pipe.preset
    rows, tsdf_s, choose_s = [], [], []
    for path in paths:
        t0 = time.perf_counter()
        upright = compute_tsdf(load_normalized(path), p.resolution, p.clip, p.upload_interior)
        tsdf_s.append(time.perf_counter() - t0)
        for true_up, r in UP_ROTATIONS.items():
            upload = rotate_volume(upright, r.T)  # the file whose right answer is true_up
            t0 = time.perf_counter()
            choice = score_ups(pipe, upload, draws=args.draws)
            choose_s.append(time.perf_counter() - t0)
            wrong = min(v for u, v in choice.scores.items() if u != true_up)
            rows.append({"mesh": path.name, "true": true_up, "picked": choice.up, "right": choice.up == true_up,
                         "margin": (wrong - choice.scores[true_up]) / choice.scores[true_up],
                         "scores": choice.scores})
    right = sum(r["right"] for r in rows)
    print(f"{pipe.preset.category} model, {len(paths)} meshes x 6 ups: {right}/{len(rows)} right "
          f"({right / len(rows):.1%}), draws {args.draws}")
    for up in UP_ROTATIONS:
        sub = [r for r in rows if r["true"] == up]
        print(f"  true {up}: {sum(r['right'] for r in sub)}/{len(sub)}")
    margins = np.array([r["margin"] for r in rows])
    print(f"  margin of the right up over the best wrong one: median {np.median(margins):+.1%}, "
          f"worst {margins.min():+.1%}")
    for r in rows:
        if not r["right"]:
            print(f"  wrong: {r['mesh']} true {r['true']} picked {r['picked']}")
    print(f"  the choice: median {np.median(choose_s):.2f} s; the TSDF it starts from: "
          f"median {np.median(tsdf_s):.2f} s")
    if args.json:
        args.json.write_text(json.dumps({"model": str(args.model), "meshes": args.meshes, "draws": args.draws,
                                         "right": right, "cases": len(rows), "choose_s": choose_s,
                                         "tsdf_s": tsdf_s, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
