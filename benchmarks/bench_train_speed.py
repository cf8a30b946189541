"""Training throughput on this machine, side by side: fp32 / bf16 autocast, channels-last / contiguous,
torch.compile, and thread counts, through the trainer's own step (forward, backward, Adam, EMA).

    .venv/bin/python benchmarks/bench_train_speed.py [--preset cpu] [--role generator] [--batch 8]
        [--iters 12] [--threads 1,2] [--compile] [--data DIR] [--json OUT]

Without ``--data`` it prepares 16 procedural chairs at the preset's resolution in a temporary folder (the
step's cost does not depend on the shapes). Each variant is a fresh run from the same seed; the first
``--warmup`` steps (oneDNN kernel selection, compilation) are not timed. Prints iterations per second and
the ratio to the fp32 channels-last baseline (the trainer's layout before bf16 was measured); thread counts
and torch.compile are timed on the fastest of the four precision/layout settings.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from wavediff.models.config import get_preset
from wavediff.models.data.prepare import prepare
from wavediff.models.training.trainer import TrainConfig, Trainer


def seconds_per_step(cfg: TrainConfig, warmup: int, iters: int) -> float:
    """Mean wall time of the trainer's step after ``warmup`` untimed ones (batch loading included)."""
    trainer = Trainer(cfg)
    batches = trainer.data.batches(cfg.batch_size, cfg.seed, with_detail=cfg.role == "detail")
    for m in trainer.nets.values():
        m.train()
    for _ in range(warmup):
        trainer.train_step(*next(batches))
        trainer.step += 1
    t0 = time.perf_counter()
    for _ in range(iters):
        trainer.train_step(*next(batches))
        trainer.step += 1
    return (time.perf_counter() - t0) / iters


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--role", default="generator", choices=["generator", "detail"])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--iters", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", default="2", help="Comma-separated thread counts for the best layout.")
    ap.add_argument("--compile", action="store_true", help="Also time torch.compile (bf16, channels-last).")
    ap.add_argument("--data", type=Path, help="A prepared folder (default: 16 chairs in a temp folder).")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    preset = get_preset(args.preset)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = Path(tmp) / "data"
            prepare("synth:chair:16:0", data, resolution=preset.resolution, levels=preset.levels, workers=1)
        threads = [int(t) for t in args.threads.split(",")]
        rows: list[dict] = []

        def measure(name: str, precision: str, channels_last: bool, compiled: bool, n_threads: int) -> None:
            torch.set_num_threads(n_threads)
            cfg = TrainConfig(role=args.role, data=str(data), out=str(Path(tmp) / f"run{len(rows)}"),
                              preset=args.preset, encoder=args.role == "generator" and preset.encoder is not None,
                              batch_size=args.batch, ckpt_every=10**9, precision=precision,
                              channels_last=channels_last, compile=compiled, threads=n_threads)
            s = seconds_per_step(cfg, args.warmup, args.iters)
            rows.append({"variant": name, "precision": precision, "channels_last": channels_last,
                         "compile": compiled, "threads": n_threads, "s_per_it": s, "it_per_s": 1 / s})
            print(f"{name:44s} {s:7.3f} s/it  {1 / s:6.2f} it/s", flush=True)

        for precision in ("fp32", "bf16"):
            for channels_last in (True, False):
                layout = "channels-last" if channels_last else "contiguous"
                measure(f"{precision} {layout}", precision, channels_last, False, threads[-1])
        best = min(rows, key=lambda r: r["s_per_it"])  # thread counts and compile on the fastest setting
        for n_threads in threads[:-1]:
            measure(f"{best['variant']}, {n_threads} thread(s)", best["precision"], best["channels_last"], False,
                    n_threads)
        if args.compile:
            measure(f"{best['variant']} + torch.compile", best["precision"], best["channels_last"], True,
                    threads[-1])
    base = rows[0]["s_per_it"]
    print(f"\n{'variant':44s} {'s/it':>7s} {'it/s':>6s} {'speed-up':>8s}")
    for r in rows:
        r["speedup"] = base / r["s_per_it"]
        print(f"{r['variant']:44s} {r['s_per_it']:7.3f} {r['it_per_s']:6.2f} {r['speedup']:7.2f}x")
    report = {"preset": args.preset, "role": args.role, "batch": args.batch, "iters": args.iters,
              "torch": torch.__version__, "rows": rows}
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
