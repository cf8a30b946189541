"""TSDF speed and accuracy: wavediff's narrow-band TSDF vs ``mesh2sdf.compute`` side by side.

    .venv/bin/python benchmarks/bench_tsdf.py [--resolution 256] [--meshes kenney_chair.glb,...] [--limit 3]

For each real furniture mesh in ../shared/meshes/furniture it times both at the same resolution on the
same normalised mesh, then checks accuracy on a random subsample of band voxels against an exact
brute-force point-triangle distance (max error in voxels), and the sign on a random subsample of all
voxels against a per-voxel generalized winding number (libigl, > 0.5 = inside). mesh2sdf is a dev
dependency (``pip install mesh2sdf``); its grid is cell-centred, so only the timing is compared with
it, not its values. The numba kernels are compiled (or loaded from numba's cache) once before timing;
that one-off cost is printed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from wavediff.models.evaluation.exact_distance import brute_force_distance
from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.tsdf import compute_tsdf, grid_points, winding_number

ROOT = Path(__file__).resolve().parents[1]

DEFAULT = "kenney_chair.glb,kaykit_armchair.glb,kenney_table.glb"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--meshes", default=DEFAULT)
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--no-mesh2sdf", action="store_true")
    args = ap.parse_args()
    folder = ROOT.parent / "shared" / "meshes" / "furniture"
    n = args.resolution
    h = 2.0 / (n - 1)
    t0 = time.perf_counter()
    compute_tsdf(load_normalized(folder / "kenney_chair.glb"), 16)
    print(f"numba compile / cache load (once per process): {time.perf_counter() - t0:.1f} s")
    print(f"{'mesh':32s} {'faces':>6s} {'ours s':>8s} {'mesh2sdf s':>10s} {'ratio':>7s} {'max err vox':>11s} "
          f"{'sign agree':>10s}")
    ratios = []
    for name in args.meshes.split(","):
        path = folder / name
        if not path.is_file():
            print(f"{name}: missing, skipped")
            continue
        mesh = load_normalized(path)
        t0 = time.perf_counter()
        sdf = compute_tsdf(mesh, n)
        ours = time.perf_counter() - t0
        theirs = float("nan")
        if not args.no_mesh2sdf:
            import mesh2sdf

            t0 = time.perf_counter()
            mesh2sdf.compute(mesh.vertices, mesh.faces, n, fix=False, level=2.0 / n)
            theirs = time.perf_counter() - t0
            ratios.append(theirs / ours)
        pts = grid_points(n)
        band = np.flatnonzero(np.abs(sdf.ravel()) < 0.1)
        pick = np.random.default_rng(0).choice(band, min(args.samples, len(band)), replace=False)
        ref = brute_force_distance(pts[pick], mesh)
        err = np.abs(np.abs(sdf.ravel()[pick]) - ref).max() / h
        anywhere = np.random.default_rng(1).choice(n**3, args.samples, replace=False)
        agree = ((sdf.ravel()[anywhere] < 0) == (winding_number(pts[anywhere], mesh) > 0.5)).mean()
        print(f"{name:32s} {len(mesh.faces):6d} {ours:8.2f} {theirs:10.2f} {theirs / ours:7.1f} {err:11.2e} "
              f"{agree:10.4f}")
    if ratios:
        print(f"geometric-mean speed ratio (mesh2sdf / ours) at {n}^3: {float(np.exp(np.mean(np.log(ratios)))):.1f}x")


if __name__ == "__main__":
    main()
