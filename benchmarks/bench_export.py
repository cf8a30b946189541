"""What storing each result format costs a worker, next to what making the shape costs.

    .venv/bin/python benchmarks/bench_export.py [--model chair] [--n 8] [--threads 2] [--json OUT]

Generates ``--n`` shapes in one batch at the model's default sampler (timed: seconds per shape), then
serialises every shape to each export format as the worker does (``export_mesh``) and reports, per
format, the mean milliseconds and kilobytes per shape; then the totals of the worker's default
``--formats glb`` against storing all five. The bytes are what each result adds to Redis's memory (for
``--result-ttl``) and to its append-only file, synced before Redis answers anyone else
(``appendfsync always``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from wavediff.client.formats import EXPORT_FORMATS
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation.mesh_io import export_mesh


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="a bundled model's name or a model folder (default: chair)")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    pipe = Pipeline.load(args.model)
    sampler, steps = pipe.card.default_sampler, pipe.card.default_steps
    pipe.generate([0], sampler=sampler, steps=2)  # warm-up
    t0 = time.perf_counter()
    shapes = pipe.generate(list(range(args.n)), sampler=sampler, steps=steps)
    per_shape_s = (time.perf_counter() - t0) / args.n
    rows = {}
    for fmt in EXPORT_FORMATS:
        ms, kb = [], []
        for shape in shapes:
            t = time.perf_counter()
            data = export_mesh(shape.mesh, fmt)
            ms.append((time.perf_counter() - t) * 1000)
            kb.append(len(data) / 1024)
        rows[fmt] = {"ms": statistics.mean(ms), "kb": statistics.mean(kb)}
    faces = statistics.mean(len(s.mesh.faces) for s in shapes)
    print(f"{pipe.name} v{pipe.preset.version}, {pipe.precision}, {args.threads} threads: {args.n} shapes "
          f"({faces:.0f} faces on average), {sampler} {steps}: {per_shape_s:.3f} s per shape to make")
    print("| format | ms per shape | KB per shape |\n|---|---|---|")
    for fmt, r in rows.items():
        print(f"| {fmt} | {r['ms']:.1f} | {r['kb']:.0f} |")
    sets = {"glb (default)": ["glb"], "all five": list(EXPORT_FORMATS)}
    totals = {name: {k: sum(rows[f][k] for f in fmts) for k in ("ms", "kb")} for name, fmts in sets.items()}
    for name, t in totals.items():
        print(f"{name}: {t['ms']:.0f} ms and {t['kb']:.0f} KB per shape; "
              f"{t['ms'] / 1000 / per_shape_s:.1%} of the time to make it")
    a, b = totals["all five"], totals["glb (default)"]
    print(f"all five / glb: {a['ms'] / b['ms']:.0f}x the time, {a['kb'] / b['kb']:.1f}x the bytes")
    if args.json:
        report = {"model": pipe.name, "version": pipe.preset.version, "precision": pipe.precision,
                  "threads": args.threads, "n": args.n, "sampler": sampler, "steps": steps,
                  "make_s_per_shape": per_shape_s, "faces": faces, "formats": rows, "totals": totals}
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
