#!/usr/bin/env python3
"""Gallery of a procedural family as the ``cpu`` models see it, and how many of its shapes stay one piece.

Each shape is rendered from its 64³ TSDF passed through the J=2 bior6.8 pyramid with the finest detail
dropped (the compact pair C, D a model of that preset stores), labelled with its seed and attributes.
The printed share of one-piece shapes says whether thin parts (wings, fins, stems) survive that
representation. Usage::

    scripts/family_gallery.py airplane docs/families/airplane.png [--n 16] [--seed 0] [--count 200]
"""

from __future__ import annotations

import argparse

import torch

from wavediff.models.data.shapes import make_shape
from wavediff.models.evaluation.connectivity import one_piece_fractions
from wavediff.models.evaluation.render import render_grid, save_png
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.wavelet import decompose


def compact_mesh(family: str, seed: int, resolution: int = 64, levels: int = 2):
    volume = torch.from_numpy(make_shape(family, seed).tsdf(resolution))[None, None].double()
    return volume_to_mesh(decompose(volume, levels).compact().squeeze().numpy())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("family")
    ap.add_argument("out")
    ap.add_argument("--n", type=int, default=16, help="shapes in the picture")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--count", type=int, default=0, help="shapes to count pieces on (default: the pictured ones)")
    ap.add_argument("--cols", type=int, default=8)
    args = ap.parse_args()
    meshes = [compact_mesh(args.family, s) for s in range(args.seed, args.seed + args.n)]
    labels = []
    for s in range(args.seed, args.seed + args.n):
        attrs = make_shape(args.family, s).attributes
        labels.append(f"{s} " + " ".join(str(v) for v in attrs.values() if not isinstance(v, bool)))
    save_png(render_grid(meshes, args.cols, size=192, labels=labels), args.out)
    counted = meshes if args.count <= args.n else meshes + [
        compact_mesh(args.family, s) for s in range(args.seed + args.n, args.seed + args.count)]
    fractions = one_piece_fractions(counted)
    print(f"{args.family}: {len(counted)} shapes, one piece {fractions}, wrote {args.out}")


if __name__ == "__main__":
    main()
