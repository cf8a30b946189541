"""Detail predictor on CPU: onnxruntime vs torch, measured side by side on the same inputs.

    .venv/bin/python benchmarks/bench_onnx.py [--model PATH] [--batch 4] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import torch

from wavediff.models.inference.pipeline import BUNDLED, Pipeline


def bench(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    path = args.model or (BUNDLED if (BUNDLED / "config.json").exists() else None)
    if path is None:
        print("no bundled model; using random cpu-preset weights")
        base = Pipeline.random("cpu")
        base.save("/tmp/wavediff-bench-onnx")
        path = "/tmp/wavediff-bench-onnx"
    pt, ox = Pipeline.load(path), Pipeline.load(path, detail_backend="onnx")
    c = pt.preset.coarse_size
    x = torch.randn(args.batch, 1, c, c, c) * pt.preset.coarse_scale
    t_torch = bench(lambda: pt.predict_detail(x), args.repeats)
    t_onnx = bench(lambda: ox.predict_detail(x), args.repeats)
    err = (pt.predict_detail(x) - ox.predict_detail(x)).abs().max().item()
    print(f"detail predictor, batch {args.batch}, threads {torch.get_num_threads()}: torch {t_torch:.3f} s, "
          f"onnxruntime {t_onnx:.3f} s, speed ratio torch/onnx {t_torch / t_onnx:.2f}x, max |diff| {err:.2e}")


if __name__ == "__main__":
    main()
