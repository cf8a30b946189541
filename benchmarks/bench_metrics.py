"""Time CD and exact EMD on S × S shape pairs at N points (default 200 × 200 at 2048, the paper's N).

CD is measured on the whole S × S matrix. Exact EMD takes about a second per 2048-point pair per
core, so by default it is measured on ``--emd-pairs`` random pairs and *extrapolated* (printed as such).

    .venv/bin/python benchmarks/bench_metrics.py                      # 200 × 200 CD, 8 EMD pairs
    .venv/bin/python benchmarks/bench_metrics.py --shapes 20 --emd-pairs 2   # a quick try
    .venv/bin/python benchmarks/bench_metrics.py --workers 2 --compare-torch

Shapes: procedural chairs and tables (models/shapes), each sampled with its own seed and stretched by a
random per-axis factor in [0.8, 1.2], then bbox-normalised as the metrics do.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def make_clouds(n_shapes: int, n_points: int, seed: int = 0, pool: int = 12) -> np.ndarray:
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.evaluation import normalize_points, sample_surface
    from wavediff.models.representation.meshing import volume_to_mesh

    meshes = [volume_to_mesh(make_shape(("chair", "table")[k % 2], k // 2).tsdf(40)) for k in range(pool)]
    rng = np.random.default_rng(seed)
    clouds = [sample_surface(meshes[k % pool], n_points, seed=seed * 100_003 + k) * rng.uniform(0.8, 1.2, 3)
              for k in range(n_shapes)]
    return normalize_points(np.stack(clouds), "bbox")


def pairs_full_metrics(n_gen: int, n_ref: int) -> int:
    """Pairs of one metric in MMD/COV/1-NNA: G×R plus the upper triangles of G×G and R×R."""
    return n_gen * n_ref + n_gen * (n_gen - 1) // 2 + n_ref * (n_ref - 1) // 2


def fmt_s(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def extrapolations(per_pair: float, s: int) -> str:
    """Seconds per pair → the S×S and 200×200 matrices and the full metrics at S+S and 2000+2000."""
    targets = {f"{s}x{s}": s * s, "200x200": 200 * 200, f"full MMD/COV/1-NNA at {s}+{s}": pairs_full_metrics(s, s),
               "full at 2000+2000": pairs_full_metrics(2000, 2000)}
    return "; ".join(f"{k}: {fmt_s(per_pair * n)}" for k, n in targets.items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=200, help="S: generated and reference sets of S shapes")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--emd-pairs", type=int, default=8, help="exact EMD pairs to time (0: skip EMD)")
    ap.add_argument("--emd-full", action="store_true", help="time EMD on the whole S × S matrix instead")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--backend", default="kdtree", choices=("kdtree", "torch"))
    ap.add_argument("--compare-torch", action="store_true", help="also time the torch CD backend on 10 × 10")
    args = ap.parse_args()

    from wavediff.models.evaluation import emd, pairwise_chamfer, pairwise_emd

    s, n = args.shapes, args.points
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# {s} x {s} shapes at {n} points; workers={args.workers}; cpus={os.cpu_count()}; "
          f"load average {load:.2f}")
    t0 = time.perf_counter()
    gen, ref = make_clouds(s, n, seed=1), make_clouds(s, n, seed=2)
    print(f"setup (meshes + sampling): {time.perf_counter() - t0:.1f} s")

    t0, c0 = time.perf_counter(), time.process_time()
    d = pairwise_chamfer(gen, ref, backend=args.backend, workers=args.workers, progress=True)
    cd_s, cd_cpu = time.perf_counter() - t0, time.process_time() - c0
    per_pair = cd_s / d.size
    cpu_note = f"; CPU time of this process {cd_cpu / d.size * 1e3:.2f} ms/pair" if args.workers == 1 else ""
    print(f"CD  {s}x{s} ({d.size} pairs, backend={args.backend}) MEASURED: {cd_s:.2f} s wall "
          f"({per_pair * 1e3:.2f} ms/pair{cpu_note})")
    bases = [("wall", per_pair)] + ([("CPU", cd_cpu / d.size)] if args.workers == 1 else [])
    for basis, per in bases:
        print(f"    EXTRAPOLATED ({basis}-time basis): {extrapolations(per, s)}")
    if args.compare_torch:
        k = min(10, s)
        t0 = time.perf_counter()
        dt = pairwise_chamfer(gen[:k], ref[:k], backend="torch", chunk=8)
        tt = (time.perf_counter() - t0) / (k * k)
        agree = float(np.abs(dt - d[:k, :k]).max())
        print(f"CD  torch backend (CPU, {k}x{k}) MEASURED: {tt * 1e3:.2f} ms/pair; max |torch - kdtree| "
              f"= {agree:.2e}")

    if args.emd_full:
        t0 = time.perf_counter()
        e = pairwise_emd(gen, ref, workers=args.workers, progress=True)
        emd_s = time.perf_counter() - t0
        print(f"EMD {s}x{s} ({e.size} pairs, exact) MEASURED: {fmt_s(emd_s)} "
              f"({emd_s / e.size:.3f} s/pair)")
    elif args.emd_pairs > 0:
        rng = np.random.default_rng(0)
        idx = rng.integers(0, s, size=(args.emd_pairs, 2))
        t0 = time.perf_counter()
        emd(gen[0], ref[0])  # first call imports POT (seconds); not a per-pair cost
        warm = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), time.process_time()
        for i, j in idx:
            emd(gen[i], ref[j])
        per = (time.perf_counter() - t0) / len(idx)
        cpu = (time.process_time() - c0) / len(idx)
        print(f"EMD exact, {len(idx)} random pairs MEASURED: {per:.3f} s/pair wall, {cpu:.3f} s/pair CPU "
              f"(one process; first call incl. POT import {warm:.1f} s)")
        w = max(1, args.workers)
        for basis, t in (("wall", per), ("CPU", cpu)):
            print(f"    EXTRAPOLATED ({basis}-time basis, {w} worker(s)): {extrapolations(t / w, s)}")


if __name__ == "__main__":
    main()
