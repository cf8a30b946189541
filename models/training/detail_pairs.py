"""Training pairs for a detail predictor that sees coarse volumes like the generator's, not only exact ones.

A detail predictor trained on exact pairs (C, D) meets, at sampling time, a generated C whose small errors it
has never seen, and the decoded shape breaks where a thin part of C is slightly off. Cascaded diffusion
models meet the same mismatch between their stages and train the later stage on corrupted conditioning
inputs (Ho et al. 2021, "conditioning augmentation"). Here the corruption is the generator's own: each
training C is noised to a step t₀ and brought back by the generator (deterministic DDIM, a few steps: an
SDEdit round trip), which keeps the shape and leaves errors of the kind sampling leaves.

The target keeps the decoded level-J−1 low-pass exact: the inverse pyramid gives ``up(C) + D`` there, so a
perturbed C' gets ``D' = D + up(C − C')`` and ``up(C') + D' = up(C) + D``. The predictor thereby learns to
undo the coarse error where the detail level can, as well as to add the detail.

The output is a prepared dataset (``models.data.prepare``'s layout), so ``wavediff train detail --data``
reads it unchanged; with ``keep_exact`` each chunk also holds the exact pairs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.diffusion.samplers import sample
from wavediff.models.diffusion.schedule import make_generators, per_sample_noise
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation import wavelet


def round_trip_steps(t0: int, stride: int) -> list[int]:
    """Descending DDIM timesteps from ``t0`` to 0, about ``stride`` apart (at least one step)."""
    n = max(1, math.ceil(t0 / stride))
    return sorted({int(round(t0 * (1 - i / n))) for i in range(n)}, reverse=True)


@torch.no_grad()
def round_trip(pipe: Pipeline, coarse: torch.Tensor, t0: int, stride: int, seeds: list[int]) -> torch.Tensor:
    """Raw coarse volumes (B,1,C,C,C) → the same after q(x_t₀ | x₀) and unconditional DDIM back to 0,
    x̂₀ clamped to the model's training range as sampling clamps it."""
    p = pipe.preset
    x0 = coarse.to(pipe.device) * p.coarse_scale
    noise = per_sample_noise(make_generators(seeds), x0.shape[1:], pipe.device)
    x_t = pipe.schedule.q_sample(x0, torch.full((x0.shape[0],), t0, device=pipe.device), noise)
    sampler = pipe.make_sampler("ddim", 1)
    sampler.timesteps = round_trip_steps(t0, stride)
    out = sample(pipe.eps_fn(), x0.shape[1:], seeds, sampler, device=pipe.device, x_T=x_t)
    return (out / p.coarse_scale).cpu()


def corrected_detail(coarse: torch.Tensor, detail: torch.Tensor, perturbed: torch.Tensor,
                     wavelet_name: str) -> torch.Tensor:
    """``D + up(C − C')``: the detail that decodes the perturbed C' to the exact level-J−1 low-pass."""
    size = tuple(detail.shape[2:])
    return detail + wavelet.synthesis(coarse - perturbed, size, wavelet_name)


def build_detail_pairs(model: str | Path, data: str | Path, out: str | Path, t_range: tuple[int, int] = (50, 300),
                       stride: int = 50, copies: int = 1, keep_exact: bool = True, batch: int = 8, seed: int = 0,
                       limit: int | None = None) -> dict[str, object]:
    """Write the perturbed set (see the module docstring). Each batch of ``batch`` shapes shares one t₀,
    drawn uniformly from ``t_range`` by ``(seed, copy, batch index)``; the noise of shape i in copy k is
    seeded by ``(seed, k, i)``, so a run is reproducible. Returns the set's meta."""
    pipe = Pipeline.load(model, precision="fp32")
    ds = CoefficientDataset(data)
    p = pipe.preset
    if (ds.config["coarse_size"], ds.config["detail_size"]) != (p.coarse_size, p.detail_size):
        raise ValueError(f"{data} does not match the model's sizes ({p.coarse_size}/{p.detail_size})")
    n = len(ds) if limit is None else min(limit, len(ds))
    target = Path(out)
    target.mkdir(parents=True, exist_ok=True)
    t_lo, t_hi = t_range
    rng_t = [np.random.default_rng([seed, k]) for k in range(copies)]
    shifts: list[float] = []
    bar = tqdm(total=n * copies, desc="detail pairs", unit="shape")
    for chunk, start in enumerate(range(0, n, batch)):
        idx = list(range(start, min(n, start + batch)))
        items = [ds[i] for i in idx]
        c = torch.from_numpy(np.stack([it[0] for it in items]))[:, None]
        d = torch.from_numpy(np.stack([it[1] for it in items]))[:, None]
        coarse, detail, meta = ([c] if keep_exact else []), ([d] if keep_exact else []), []
        if keep_exact:
            meta += [{"id": ds.ids[i], "t0": -1} for i in idx]
        for k in range(copies):
            t0 = int(rng_t[k].integers(t_lo, t_hi + 1))
            seeds = [int(np.random.SeedSequence([seed, k, i]).generate_state(1)[0]) for i in idx]
            c2 = round_trip(pipe, c, t0, stride, seeds)
            coarse.append(c2)
            detail.append(corrected_detail(c, d, c2, p.wavelet))
            meta += [{"id": f"{ds.ids[i]}~{k}", "t0": t0} for i in idx]
            shifts += ((c2 - c).flatten(1).norm(dim=1) / c.flatten(1).norm(dim=1)).tolist()
            bar.update(len(idx))
        stem = target / f"chunk_{chunk:05d}"
        np.save(f"{stem}.coarse.npy", torch.cat(coarse)[:, 0].numpy().astype(np.float32))
        np.save(f"{stem}.detail.npy", torch.cat(detail)[:, 0].numpy().astype(np.float32))
        Path(f"{stem}.json").write_text(json.dumps({"shapes": meta}))
    bar.close()
    info = {"model": str(model), "source": str(data), "t_range": list(t_range), "stride": stride, "copies": copies,
            "keep_exact": keep_exact, "seed": seed, "shapes": n,
            "relative_coarse_change_median": float(np.median(shifts)) if shifts else 0.0}
    (target / "dataset.json").write_text(json.dumps({**ds.config, "detail_pairs": info}, indent=1))
    return info
