"""Does a shape's code steer a sample, and does its own x_T? Held-out chairs sampled back, side by side.

    .venv/bin/python benchmarks/bench_noise.py [--model PATH] [--data data/chair64_holdout] [--n 8] \
        [--seeds 2] [--guidance 1,3] [--json OUT]

For each of the first ``--n`` held-out chairs, its code z = Enc(C) conditions a sample, and the sample's
coarse volume is compared (L2, the networks' scaled units) with every chair's ground truth C:

- ``seed/ddpm100/w``: DDPM 100 from ``--seeds`` seeds' noise (the paper's conditional sampling), with
  classifier-free guidance ε_u + w·(ε_c − ε_u) for each w of ``--guidance`` (w = 1: plain conditional;
  the model was trained with 20% of codes dropped, so ε_u exists);
- ``inverted/ddimK``: DDIM (η = 0) with K steps from the chair's own x_T, found by 50-step DDIM inversion
  under its code (``Pipeline.invert_noise``).

Per row: ``own`` = mean distance to the chair's own C, ``other`` = mean distance to the other chairs' C,
``identified`` = fraction of samples nearest to their own chair (chance 1/n), and ``pairwise`` = mean
distance between two chairs' ground truths (the scale of "far").
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.diffusion.samplers import sample
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.inference.pipeline import Pipeline


def scores(samples: torch.Tensor, truth: torch.Tensor) -> dict[str, float]:
    """own / other distance and identification rate of samples (k, n, ...) against truths (n, ...)."""
    n = truth.shape[0]
    d = torch.stack([torch.cdist(s.reshape(n, -1), truth.reshape(n, -1)) for s in samples])  # (k, n, n)
    off = ~torch.eye(n, dtype=torch.bool)
    return {"own": float(d.diagonal(dim1=1, dim2=2).mean()), "other": float(d[:, off].mean()),
            "identified": float((d.argmin(2) == torch.arange(n)).float().mean())}


def guided(pipe: Pipeline, codes: list[ShapeCode], w: float):
    proj, mask = pipe.conditioning(codes)

    def eps(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        cond = pipe.eps(x, t, z_mask=mask, z_proj=proj)
        if w == 1.0:
            return cond
        uncond = pipe.eps(x, t, z_mask=torch.zeros_like(mask), z_proj=proj)
        return uncond + w * (cond - uncond)

    return eps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--data", default="data/chair64_holdout")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--guidance", default="1,3", help="comma-separated classifier-free guidance weights")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    pipe = Pipeline.load(args.model)
    ds = CoefficientDataset(args.data)
    coarse = torch.from_numpy(np.stack([ds[i][0] for i in range(args.n)]))[:, None].float()
    truth = coarse * pipe.preset.coarse_scale
    codes = pipe.codes_of_coarse(truth)
    c = pipe.preset.coarse_size
    report: dict = {"model": args.model or "bundled", "n": args.n,
                    "pairwise": float(torch.pdist(truth.reshape(args.n, -1)).mean()), "rows": {}}
    for w in (float(v) for v in args.guidance.split(",")):
        t0 = time.perf_counter()
        s = pipe.make_sampler("ddpm", 100)
        out = torch.stack([sample(guided(pipe, codes, w), (1, c, c, c), [seed] * args.n, s)
                           for seed in range(args.seeds)])
        report["rows"][f"seed/ddpm100/w{w:g}"] = {**scores(out, truth), "seconds": time.perf_counter() - t0}
        print(f"seed/ddpm100/w{w:g}", json.dumps(report["rows"][f"seed/ddpm100/w{w:g}"]), flush=True)
    t0 = time.perf_counter()
    noisy = pipe.invert_noise(truth, codes)
    t_inv = time.perf_counter() - t0
    for steps in (50, 100):
        t0 = time.perf_counter()
        out = pipe.sample_coarse([0] * args.n, "ddim", steps, codes=noisy, use_noise=True)
        row = {**scores(out[None], truth), "seconds": time.perf_counter() - t0 + t_inv}
        report["rows"][f"inverted/ddim{steps}"] = row
        print(f"inverted/ddim{steps}", json.dumps(row), flush=True)
    print("pairwise", report["pairwise"])
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
