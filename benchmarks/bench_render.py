"""Seconds per software render of a 20,480-face sphere (the size of a served mesh) at 256², the
renderer behind ``wavediff evaluate`` galleries and image reconstruction inputs.

    .venv/bin/python benchmarks/bench_render.py [--size 256] [--rounds 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import trimesh

from wavediff.models.evaluation.render import render_mesh


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    sphere = trimesh.creation.icosphere(subdivisions=5)
    render_mesh(sphere, 64)  # warm caches
    seconds = []
    for _ in range(args.rounds):
        t0 = time.perf_counter()
        render_mesh(sphere, args.size)
        seconds.append(time.perf_counter() - t0)
    print(f"{len(sphere.faces)} faces at {args.size}²: median {statistics.median(seconds):.3f} s, "
          f"min {min(seconds):.3f} s over {args.rounds} rounds")


if __name__ == "__main__":
    main()
