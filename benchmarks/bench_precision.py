"""fp32 against bf16 serving of a model folder, side by side: speed of generate and the drift it causes.

    .venv/bin/python benchmarks/bench_precision.py [--model PATH] [--n 8] [--batch 8] [--threads 2] [--json OUT]

For a trained model (the bundled chair by default) the drift is measured where users see it: the same
seeds through both precisions, then the Chamfer distance between their meshes, beside the distance between
two different seeds' meshes (the size of a real change). Also the largest |Δε̂| of one forward and the
relative L2 difference of the sampled coarse volumes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.inference.pipeline import Pipeline


def timed_generate(pipe: Pipeline, seeds: list[int], batch: int, sampler: str, steps: int) -> tuple[list, float]:
    shapes, t0 = [], time.perf_counter()
    for i in range(0, len(seeds), batch):
        shapes += pipe.generate(seeds[i:i + batch], sampler, steps)
    return shapes, (time.perf_counter() - t0) / len(seeds)


def cd(a, b) -> float:
    return float(chamfer_distance(sample_surface(a, 2048, seed=0), sample_surface(b, 2048, seed=0)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=None, help="Model folder (default: the bundled one).")
    ap.add_argument("--n", type=int, default=8, help="Shapes per precision (seeds 5000..).")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    fp32 = Pipeline.load(args.model, precision="fp32")
    bf16 = Pipeline.load(args.model, precision="bf16")
    sampler, steps = fp32.preset.default_sampler, fp32.preset.default_steps
    seeds = list(range(5000, 5000 + args.n))
    # warm-up: oneDNN picks its kernels on the first call of each shape
    for p in (fp32, bf16):
        p.generate(seeds[: args.batch], sampler, 2)
    report: dict = {"model": fp32.name, "sampler": sampler, "steps": steps, "batch": args.batch,
                    "threads": args.threads, "torch": torch.__version__}
    runs: dict[str, list[float]] = {"fp32": [], "bf16": []}
    first: dict[str, list] = {}
    last: dict[str, list] = {}
    for _ in range(args.rounds):  # alternate, and keep each precision's fastest round: a shared machine
        for name, p in (("fp32", fp32), ("bf16", bf16)):
            made, seconds = timed_generate(p, seeds, args.batch, sampler, steps)
            runs[name].append(seconds)
            first.setdefault(name, made)
            last[name] = made
    a, b, a2 = first["fp32"], first["bf16"], last["fp32"]
    for name in runs:
        report[f"{name}_s_per_shape"] = min(runs[name])
        report[f"{name}_rounds_s"] = runs[name]
    report["speedup"] = report["fp32_s_per_shape"] / report["bf16_s_per_shape"]
    c = fp32.preset.coarse_size
    x = torch.randn(args.batch, 1, c, c, c, generator=torch.Generator().manual_seed(0))
    t = torch.linspace(0, 999, args.batch).long()
    with torch.inference_mode():
        ref = fp32.eps(x, t)
        report["max_abs_eps_diff"] = float((bf16.eps(x, t) - ref).abs().max())
        report["eps_std"] = float(ref.std())
    ca, cb = np.stack([s.coarse for s in a]), np.stack([s.coarse for s in b])
    report["coarse_rel_l2_bf16_vs_fp32"] = float(np.linalg.norm(cb - ca) / np.linalg.norm(ca))
    report["coarse_rel_l2_between_seeds"] = float(np.linalg.norm(ca[1:] - ca[:-1]) / np.linalg.norm(ca[:-1]))
    report["mesh_cd_bf16_vs_fp32"] = [cd(sa.mesh, sb.mesh) for sa, sb in zip(a, b, strict=True)]
    report["mesh_cd_between_seeds_fp32"] = [cd(s1.mesh, s2.mesh) for s1, s2 in zip(a[:-1], a[1:], strict=True)]
    report["fp32_repeat_identical"] = all(np.array_equal(s1.coarse, s2.coarse) for s1, s2 in zip(a, a2, strict=True))
    for key in ("mesh_cd_bf16_vs_fp32", "mesh_cd_between_seeds_fp32"):
        report[f"{key}_median"] = float(np.median(report[key]))
    print(json.dumps(report, indent=1))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
