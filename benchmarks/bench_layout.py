"""The networks' memory format on the CPU: contiguous against channels-last, side by side.

    .venv/bin/python benchmarks/bench_layout.py [--model models/weights/chair] [--meshes '*chair*']
        [--limit 6] [--precisions fp32] [--json OUT]
    .venv/bin/python benchmarks/bench_layout.py --random-preset nwd --repeats 1

For each precision: the seconds of one generator and one detail-predictor forward at batch 1 in each layout,
and one invert job per real chair at the service's defaults (upload volume → DDIM inversion → DDIM back →
detail → mesh), each layout twice per chair in A-B-B-A order so that the CPU's drift over minutes falls
on both alike. Prints the ratio contiguous / channels-last per chair, its median and range, and each
layout's own Chamfer distance to the input (the two differ only by fp32 rounding). ``--random-preset nwd``
times the forwards of the paper's networks at the paper's sizes instead (random weights, as the imported
256³ models run; no invert jobs). To see an AVX2-only CPU on a newer one, run it with
``ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from bench_conv3d import best_of
from furniture import matching

from wavediff.client.contract import ITERATED_INVERSION_STEPS
from wavediff.models.inference.inversion import invert
from wavediff.models.inference.pipeline import Pipeline, serving_layout
from wavediff.models.precision import bf16_supported
from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.upload import volume_of_mesh

LAYOUTS = {"contiguous": torch.contiguous_format, "channels_last": torch.channels_last_3d}


def forwards(pipe: Pipeline, repeats: int) -> dict[str, float]:
    """Seconds of one batch-1 forward of each network in each layout (best of three means)."""
    p = pipe.preset
    c, d = p.sizes[-1], p.detail_size
    g = torch.Generator().manual_seed(0)
    x, xd, t = torch.randn(1, 1, c, c, c, generator=g), torch.randn(1, 1, d, d, d, generator=g), torch.tensor([500])
    z = torch.randn(1, p.generator.latent_dim, generator=g) if p.generator.latent_dim else None
    out: dict[str, float] = {}
    with torch.inference_mode():
        for name, fmt in LAYOUTS.items():
            pipe.set_layout(fmt)
            out[f"generator_{name}_s"] = round(best_of(lambda: pipe.nets["generator"](x, t, z), repeats), 4)
            out[f"detail_{name}_s"] = round(best_of(lambda: pipe.nets["detail"](xd), repeats), 4)
    for net in ("generator", "detail"):
        out[f"{net}_ratio"] = round(out[f"{net}_contiguous_s"] / out[f"{net}_channels_last_s"], 3)
    return out


def invert_rows(pipe: Pipeline, paths: list[Path]) -> list[dict]:
    """Per chair: each layout's seconds (the faster of two) and Chamfer, in A-B-B-A order after a warm-up."""
    rows, p = [], pipe.preset
    for path in paths:  # the upload as a job gets it, then the job's inversion and sampling back
        volume = volume_of_mesh(load_normalized(path.read_bytes(), file_type=path.suffix[1:]), p.resolution, p.clip,
                                p.upload_interior)
        for fmt in LAYOUTS.values():  # warm-up: oneDNN's primitives for both layouts
            pipe.set_layout(fmt)
            invert(pipe, volume, steps=ITERATED_INVERSION_STEPS, refine_steps=0)
        seconds: dict[str, list[float]] = {k: [] for k in LAYOUTS}
        cd: dict[str, float] = {}
        for order in (list(LAYOUTS), list(LAYOUTS)[::-1]):
            for name in order:
                pipe.set_layout(LAYOUTS[name])
                t0 = time.perf_counter()
                res = invert(pipe, volume, steps=ITERATED_INVERSION_STEPS, refine_steps=0)
                seconds[name].append(time.perf_counter() - t0)
                cd[name] = res.chamfer * 1e3
        row = {"mesh": path.name, **{f"{k}_s": round(min(v), 2) for k, v in seconds.items()},
               **{f"{k}_cd_x1e3": round(v, 4) for k, v in cd.items()}}
        row["ratio"] = round(min(seconds["contiguous"]) / min(seconds["channels_last"]), 3)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(Path(__file__).resolve().parents[1] / "models" / "weights" / "chair"))
    ap.add_argument("--meshes", default="*chair*")
    ap.add_argument("--limit", type=int, default=6)
    ap.add_argument("--precisions", default="fp32", help="comma-separated: fp32, bf16 (bf16 only where fast)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--random-preset", help="time this preset's networks with random weights (no invert jobs)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    paths = [] if args.random_preset else matching(args.meshes)[: args.limit]
    report: dict = {"torch": torch.__version__, "threads": torch.get_num_threads(), "meshes": len(paths),
                    "precisions": {}}
    for precision in args.precisions.split(","):
        if precision == "bf16" and not bf16_supported("cpu"):
            print("bf16 is not fast on this CPU: skipped")
            continue
        if args.random_preset:
            rnd = Pipeline.random(args.random_preset)
            pipe = Pipeline(rnd.preset, rnd.nets, precision=precision, name=rnd.name)
        else:
            pipe = Pipeline.load(args.model, precision=precision)
        served = next(k for k, fmt in LAYOUTS.items() if fmt == serving_layout(pipe.device, precision))
        entry = {"served": served, "forwards": forwards(pipe, args.repeats), "invert": invert_rows(pipe, paths)}
        ratios = [r["ratio"] for r in entry["invert"]]
        if ratios:
            entry["invert_ratio_median"] = round(statistics.median(ratios), 3)
            entry["invert_ratio_range"] = [min(ratios), max(ratios)]
        report["precisions"][precision] = entry
        f = entry["forwards"]
        print(f"{precision} (served {served}): generator forward {f['generator_contiguous_s']} s contiguous, "
              f"{f['generator_channels_last_s']} s channels-last ({f['generator_ratio']}×); detail "
              f"{f['detail_contiguous_s']} / {f['detail_channels_last_s']} s ({f['detail_ratio']}×)")
        if ratios:
            print(f"{precision}: invert job contiguous / channels-last, median {entry['invert_ratio_median']}× "
                  f"(range {min(ratios)}–{max(ratios)}) over {len(ratios)} chairs")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
