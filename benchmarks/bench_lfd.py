"""Time Light Field Distance: descriptors per shape, matching per pair, against the PyPI package's per-pair route.

    .venv/bin/python benchmarks/bench_lfd.py                 # 24 shapes, 1 and 2 tool runs at a time
    .venv/bin/python benchmarks/bench_lfd.py --shapes 8 --pypi-pairs 2

wavediff describes each shape once (``3DAlignment``, ~0.5 s) and matches descriptors in numpy, so a set of
S + S shapes costs 2S descriptor runs plus the pairs' matching. PyPI ``light-field-distance``'s
``get_distance`` re-runs ``3DAlignment`` on both meshes for every pair; that route is timed here on
``--pypi-pairs`` pairs with the same binaries (its ``Distance`` matcher included), beside wavediff's.
Shapes: procedural chairs and tables meshed from a 64³ TSDF, the bundled models' output size.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np


def pairs_full_metrics(n_gen: int, n_ref: int) -> int:
    return n_gen * n_ref + n_gen * (n_gen - 1) // 2 + n_ref * (n_ref - 1) // 2


def pypi_route(tool: object, env: dict[str, str], a: object, b: object) -> int:
    """What PyPI's ``LightFieldDistance().get_distance`` does per pair: describe both, run ``Distance``."""
    from wavediff.models.evaluation import lfd

    assert isinstance(tool, lfd.LFDTool)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        lfd.stage(work, tool)
        for stem, mesh in (("a", a), ("b", b)):
            lfd._write_obj(work / f"{stem}.obj", mesh.vertices, mesh.faces)  # type: ignore[attr-defined]
            subprocess.run([str(tool.home / "3DAlignment"), stem], cwd=work, env=env, check=True,
                           capture_output=True)
        out = subprocess.run([str(tool.home / "Distance"), "a", "b"], cwd=work, capture_output=True).stdout
        return int(out.split(b"SIMILARITY:")[1].split()[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=24)
    ap.add_argument("--pypi-pairs", type=int, default=4)
    args = ap.parse_args()

    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.evaluation import lfd
    from wavediff.models.representation.meshing import volume_to_mesh

    tool = lfd.LFDTool.find()
    meshes = [volume_to_mesh(make_shape(("chair", "table")[k % 2], k // 2).tsdf(64)) for k in range(args.shapes)]
    faces = np.array([len(m.faces) for m in meshes])
    print(f"{args.shapes} procedural chairs/tables at 64^3: {faces.mean():.0f} faces on average")
    per_shape = {}
    for workers in (1, 2):
        t = time.perf_counter()
        desc = lfd.describe_meshes(meshes, workers=workers, tool=tool)
        per_shape[workers] = (time.perf_counter() - t) / len(meshes)
        print(f"descriptors, {workers} at a time: {per_shape[workers]:.3f} s/shape wall (Xvfb start included)")
    t = time.perf_counter()
    d = lfd.pairwise_lfd(desc, desc, tool)
    n = d.size
    match = (time.perf_counter() - t) / n
    print(f"matching: {match * 1e3:.2f} ms/pair ({n} pairs)")
    with lfd.virtual_display() as env:
        t = time.perf_counter()
        for k in range(args.pypi_pairs):
            pypi_route(tool, env, meshes[k], meshes[k + 1])
        pypi = (time.perf_counter() - t) / max(1, args.pypi_pairs)
    ours = 2 * per_shape[1] + match
    print(f"one pair from scratch: PyPI route {pypi:.2f} s, wavediff {ours:.2f} s (1 run at a time)")
    for s in (40, 200, 2000):
        pairs = pairs_full_metrics(s, s)
        print(f"MMD/COV/1-NNA-LFD at {s}+{s} ({pairs} pairs): wavediff {2 * s * per_shape[2] + pairs * match:.0f} s "
              f"(2 at a time; extrapolated), PyPI route {pairs * pypi:.0f} s (extrapolated), "
              f"ratio {pairs * pypi / (2 * s * per_shape[2] + pairs * match):.0f}x")


if __name__ == "__main__":
    main()
