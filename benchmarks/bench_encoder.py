"""Does z = Enc(C) carry the shape? Codes of held-out shapes, measured for one or more models side by side.

    .venv/bin/python benchmarks/bench_encoder.py --model models/weights/chair [--model runs/x/export] \
        [--data data/chair64_holdout] [--n 32] [--draws 16] [--json OUT]

Per model, on the first ``--n`` shapes of a prepared held-out set:
- spread: mean pairwise distance between codes over their mean norm (for z, and for the per-block AdaGN
  projections W·z + b the generator actually sees). A collapsed encoder gives ~0.
- ε-MSE of the generator on each shape's noised coarse volume (the same ``--draws`` (t, ε) per shape for
  every row): unconditional, with the shape's own code, and with another shape's code (the next one).
  ``gain`` = uncond / own; ``identified`` = fraction of shapes whose own code beats the other one.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.dataset import CoefficientDataset  # noqa: E402
from models.pipeline import Pipeline  # noqa: E402


def spread(x: torch.Tensor) -> float:
    n = x.shape[0]
    return float(torch.cdist(x, x).sum() / (n * (n - 1)) / x.norm(dim=1).mean())


@torch.no_grad()
def measure(pipe: Pipeline, coarse: torch.Tensor, draws: int, seed: int = 0) -> dict:
    z = pipe.encode(coarse)
    proj = torch.cat(pipe.nets["generator"].latent_projections(z), dim=1)
    x0 = coarse * pipe.preset.coarse_scale
    n = x0.shape[0]
    g = torch.Generator().manual_seed(seed)
    t = torch.randint(0, pipe.schedule.T, (draws, n), generator=g)
    noise = torch.randn((draws, *x0.shape), generator=g)
    other = torch.roll(torch.arange(n), 1)
    mse = {"uncond": torch.zeros(n), "own": torch.zeros(n), "other": torch.zeros(n)}
    for d in range(draws):
        x_t = pipe.schedule.q_sample(x0, t[d], noise[d])
        for name, zz, mask in (("uncond", z, torch.zeros(n)), ("own", z, torch.ones(n)),
                               ("other", z[other], torch.ones(n))):
            eps = pipe.eps(x_t, t[d], zz, mask)
            mse[name] += ((eps - noise[d]) ** 2).mean(dim=(1, 2, 3, 4)) / draws
    return {
        "z_spread": spread(z), "proj_spread": spread(proj), "z_norm": float(z.norm(dim=1).mean()),
        **{f"mse_{k}": float(v.mean()) for k, v in mse.items()},
        "gain": float(mse["uncond"].mean() / mse["own"].mean()),
        "identified": float((mse["own"] < mse["other"]).float().mean()),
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
                  f"gain {r['gain']:.3f} vs {base['gain']:.3f}, identified {r['identified']:.2f} vs "
                  f"{base['identified']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
