"""Does z = Enc(C) carry the shape? Codes of held-out shapes, measured for one or more models side by side.

    .venv/bin/python benchmarks/bench_encoder.py --model models/weights/chair [--model runs/x/export] \
        [--data data/chair64_holdout] [--n 32] [--draws 16] [--json OUT]

Per model, on the first ``--n`` shapes of a prepared held-out set:
- spread: mean pairwise distance between codes over their mean norm (for z, and for the per-block AdaGN
  projections W·z + b the generator actually sees). A collapsed encoder gives ~0.
- ε-MSE of the generator on each shape's noised coarse volume, in bins of t (``--draws`` draws of
  (t, ε) per shape and bin, the same for every row): unconditional, with the shape's own code, and with
  another shape's code (the next one). ``gain_by_bin`` = uncond / own; ``identified_t300`` = fraction of
  shapes whose own code beats the other one over t ≥ 300 (at small t, x_t shows the shape and no code
  helps).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.inference.codes import spread
from wavediff.models.inference.pipeline import Pipeline

BINS = ((0, 100), (100, 300), (300, 500), (500, 700), (700, 1000))


@torch.no_grad()
def measure(pipe: Pipeline, coarse: torch.Tensor, draws: int, seed: int = 0) -> dict:
    z = pipe.encode(coarse)
    proj = torch.cat(pipe.nets["generator"].latent_projections(z), dim=1)
    x0 = coarse * pipe.preset.coarse_scale
    n = x0.shape[0]
    g = torch.Generator().manual_seed(seed)
    other = torch.roll(torch.arange(n), 1)
    rows = (("uncond", z, torch.zeros(n)), ("own", z, torch.ones(n)), ("other", z[other], torch.ones(n)))
    mse = {k: torch.zeros(len(BINS), n) for k, _, _ in rows}
    for b, (lo, hi) in enumerate(BINS):
        for _ in range(draws):
            t = torch.randint(lo, hi, (n,), generator=g)
            noise = torch.randn(x0.shape, generator=g)
            x_t = pipe.schedule.q_sample(x0, t, noise)
            for name, zz, mask in rows:
                mse[name][b] += ((pipe.eps(x_t, t, zz, mask) - noise) ** 2).mean(dim=(1, 2, 3, 4)) / draws
    mid = slice(2, None)  # t >= 300: where x_t has lost enough of the shape for a code to matter
    return {
        "z_spread": spread(z.numpy()), "proj_spread": spread(proj.numpy()), "z_norm": float(z.norm(dim=1).mean()),
        "bins": [list(b) for b in BINS],
        **{f"mse_{k}_x1e3": [round(1e3 * float(v), 4) for v in m.mean(1)] for k, m in mse.items()},
        "gain_by_bin": [round(float(u / o), 4) for u, o in zip(mse["uncond"].mean(1), mse["own"].mean(1),
                                                               strict=True)],
        "identified_t300": float((mse["own"][mid].sum(0) < mse["other"][mid].sum(0)).float().mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", action="append", help="model folder (repeatable; default: the bundled model)")
    ap.add_argument("--data", default="data/chair64_holdout", help="prepared held-out set (`wavediff prepare`)")
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--draws", type=int, default=16)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    ds = CoefficientDataset(args.data)
    coarse = torch.from_numpy(np.stack([ds[i][0] for i in range(min(args.n, len(ds)))]))[:, None].float()
    rows = []
    for model in args.model or [None]:
        pipe = Pipeline.load(model)
        row = {"model": model or "bundled", "encoder_head": pipe.preset.encoder.head,
               **measure(pipe, coarse, args.draws)}
        rows.append(row)
        print(json.dumps(row))
    if len(rows) > 1:
        base = rows[0]
        for r in rows[1:]:
            print(f"{r['model']} vs {base['model']}: z spread ×{r['z_spread'] / base['z_spread']:.1f}, "
                  f"projection spread ×{r['proj_spread'] / base['proj_spread']:.1f}, "
                  f"gain by t bin {r['gain_by_bin']} vs {base['gain_by_bin']}, "
                  f"identified (t ≥ 300) {r['identified_t300']:.2f} vs {base['identified_t300']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
