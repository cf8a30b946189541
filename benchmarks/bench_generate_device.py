#!/usr/bin/env python3
"""Seconds per generated shape on one device, one precision beside another, measured in one run.

    .venv/bin/python benchmarks/bench_generate_device.py [--preset nwd] [--device cuda]
        [--precisions fp32,bf16,fp16] [--runs dpmsolver:20,ddim:50] [--batch 1] [--json OUT]

Weights' values do not change speed, so a random-init network of the preset's size serves (the ``nwd``
preset: the authors' 31 M-parameter generator and 68 M detail predictor at 256³). Each row is noise → C
(the sampler) → D (the detail predictor) → inverse wavelet, after one warm-up shape; meshing runs on the CPU
and is measured on a real chair by ``bench_nwd_speed.py``. Also printed: each precision's coarse volume
against fp32's from the same seed (relative L2), the scale of what a lower precision changes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from wavediff.models.config import get_preset
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.nn.checkpoint import build_networks


def _sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def shape_seconds(pipe: Pipeline, sampler: str, steps: int, batch: int) -> tuple[float, torch.Tensor]:
    """Seconds per shape for one batch of ``batch`` seeds, and the first seed's coarse volume."""
    seeds = list(range(batch))
    _sync(pipe.device)
    t0 = time.perf_counter()
    coarse = pipe.sample_coarse(seeds, sampler, steps)
    pipe.decode(coarse)
    _sync(pipe.device)
    return (time.perf_counter() - t0) / batch, coarse[0].float().cpu()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="nwd")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--precisions", default="fp32,bf16,fp16")
    ap.add_argument("--runs", default="dpmsolver:20,ddim:50", help="sampler:steps, comma-separated")
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    preset = get_preset(args.preset)
    runs = [(r.split(":")[0], int(r.split(":")[1])) for r in args.runs.split(",")]
    torch.manual_seed(0)
    nets = build_networks(preset)
    rows: dict[str, dict[str, float]] = {}
    reference: dict[str, torch.Tensor] = {}
    for precision in args.precisions.split(","):
        pipe = Pipeline(preset, nets, device=args.device, precision=precision, name=f"{args.preset}-random")
        shape_seconds(pipe, *runs[0][:2], 1)  # warm-up: kernels chosen, memory pools filled
        row: dict[str, float] = {}
        for sampler, steps in runs:
            seconds, coarse = shape_seconds(pipe, sampler, steps, args.batch)
            row[f"{sampler}{steps}_s_per_shape"] = seconds
            key = f"{sampler}{steps}"
            reference.setdefault(key, coarse)  # the first precision listed is the reference
            row[f"{key}_coarse_rel_l2_vs_{args.precisions.split(',')[0]}"] = float(
                (coarse - reference[key]).norm() / reference[key].norm().clamp_min(1e-30))
            print(f"{args.preset} {args.device} {precision:5s} {sampler} {steps}: {seconds:.2f} s / shape",
                  flush=True)
        rows[precision] = row
    report = {"preset": args.preset, "device": args.device, "batch": args.batch, "torch": torch.__version__,
              "gpu": torch.cuda.get_device_name(0) if torch.device(args.device).type == "cuda" else None,
              "rows": rows}
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
