"""fp32 3-D convolutions on the CPU: PyTorch's own kernel choice against oneDNN always (``models/nn/layers.py``).

    .venv/bin/python benchmarks/bench_conv3d.py [--model models/weights/chair] [--batches 1,2,8] [--json OUT]

For the model's generator and detail predictor, at each batch size: the seconds of one forward with
PyTorch's choice (``slow_conv3d`` where ``N·C·D·H <= 20480`` at batch 1) and with oneDNN for every
convolution, measured alternately in the same process, and their ratio; the largest difference between the
two outputs; and, where bfloat16 is fast here, the bf16-autocast forward beside them. Then one invert of
a real chair at the API's defaults (``--invert-mesh``; code → x_T by DDIM inversion 50 → DDIM 50 → detail
→ mesh, no refinement, batch 1), both ways alternately, and in bf16 beside them. Per convolution shape of
the generator at batch 1, the same two timings show where the difference comes from. The two ways always
alternate within one process because this shared CPU's speed drifts by up to 2× over minutes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
import trimesh
from torch import nn

from wavediff.models.inference.inversion import invert
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.nn import layers
from wavediff.models.precision import bf16_supported

FURNITURE = Path(__file__).resolve().parents[2] / "shared" / "meshes" / "furniture"


@contextmanager
def pytorch_choice() -> Iterator[None]:
    """Inside the block, :class:`layers.Conv3d` runs ``nn.Conv3d.forward`` (PyTorch's own kernel choice)."""
    forward = layers.Conv3d.forward
    layers.Conv3d.forward = nn.Conv3d.forward  # type: ignore[method-assign]
    try:
        yield
    finally:
        layers.Conv3d.forward = forward  # type: ignore[method-assign]


def best_of(fn: Callable[[], object], repeats: int, rounds: int = 3) -> float:
    """The fastest of ``rounds`` means of ``repeats`` calls, after one warm-up call (seconds)."""
    fn()
    means = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        means.append((time.perf_counter() - t0) / repeats)
    return min(means)


def side_by_side(run: Callable[[], torch.Tensor], repeats: int) -> dict[str, float]:
    with torch.no_grad():
        with pytorch_choice():
            ref = run()
            native = best_of(run, repeats)
        fast = best_of(run, repeats)
        drift = (run() - ref).abs().max().item()
    return {"pytorch_s": round(native, 4), "onednn_s": round(fast, 4), "speedup": round(native / fast, 2),
            "max_abs_diff": drift}


def conv_shapes(net: nn.Module, run: Callable[[], torch.Tensor]) -> list[tuple[layers.Conv3d, tuple[int, ...]]]:
    """Each distinct (convolution, input shape) of one forward."""
    seen: dict[tuple, tuple[layers.Conv3d, tuple[int, ...]]] = {}

    def record(m: layers.Conv3d, args: tuple[torch.Tensor, ...]) -> None:
        key = (m.in_channels, m.out_channels, m.kernel_size, m.stride, tuple(args[0].shape))
        seen.setdefault(key, (m, tuple(args[0].shape)))

    hooks = [m.register_forward_pre_hook(record) for m in net.modules() if isinstance(m, layers.Conv3d)]
    with torch.no_grad():
        run()
    for h in hooks:
        h.remove()
    return list(seen.values())


def invert_row(model: str, mesh: trimesh.Trimesh, bf16: bool, rounds: int = 2) -> dict[str, float]:
    """Seconds of one invert (the worker's call at the API's defaults) with PyTorch's kernel choice and with
    oneDNN, fp32, alternating, best of ``rounds``; bf16 beside them where it is fast."""
    pipes = {"fp32": Pipeline.load(model, precision="fp32")}
    if bf16:
        pipes["bf16"] = Pipeline.load(model, precision="bf16")

    def once(pipe: Pipeline) -> float:
        t0 = time.perf_counter()
        invert(pipe, mesh, sampler="ddim", steps=50, refine_steps=0)
        return time.perf_counter() - t0

    times: dict[str, list[float]] = {k: [] for k in ("pytorch_s", "onednn_s", "bf16_s")}
    once(pipes["fp32"])  # warm-up: numba's meshing kernels, oneDNN's primitive cache
    for _ in range(rounds):
        with pytorch_choice():
            times["pytorch_s"].append(once(pipes["fp32"]))
        times["onednn_s"].append(once(pipes["fp32"]))
        if bf16:
            times["bf16_s"].append(once(pipes["bf16"]))
    row = {k: round(min(v), 2) for k, v in times.items() if v}
    row["speedup"] = round(row["pytorch_s"] / row["onednn_s"], 2)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=str(Path(__file__).resolve().parents[1] / "models" / "weights" / "chair"))
    ap.add_argument("--batches", default="1,2,8")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--invert-mesh", type=Path, default=FURNITURE / "kenney_chair.glb")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    pipe = Pipeline.load(args.model, precision="fp32")
    p = pipe.preset
    torch.manual_seed(0)
    report: dict = {"model": pipe.name, "threads": torch.get_num_threads(), "torch": torch.__version__,
                    "bf16_fast_here": bf16_supported("cpu"), "networks": [], "generator_convs_batch1": []}
    gen, det = pipe.nets["generator"], pipe.nets["detail"]
    c, d = p.sizes[-1], p.detail_size
    for b in (int(v) for v in args.batches.split(",")):
        x, t = torch.randn(b, 1, c, c, c), torch.full((b,), 500)
        z = torch.randn(b, p.generator.latent_dim) if p.generator.latent_dim else None
        xd = torch.randn(b, 1, d, d, d)
        for name, run in (("generator", lambda x=x, t=t, z=z: gen(x, t, z)), ("detail", lambda xd=xd: det(xd))):
            row = {"network": name, "batch": b, **side_by_side(run, args.repeats)}
            if report["bf16_fast_here"]:
                def bf16(run: Callable[[], torch.Tensor] = run) -> torch.Tensor:
                    with torch.autocast("cpu", dtype=torch.bfloat16):
                        return run()
                with torch.no_grad():
                    row["bf16_s"] = round(best_of(bf16, args.repeats), 4)
            report["networks"].append(row)
            print(json.dumps(row), flush=True)
    x, t = torch.randn(1, 1, c, c, c), torch.full((1,), 500)
    z = torch.randn(1, p.generator.latent_dim) if p.generator.latent_dim else None
    for conv, shape in conv_shapes(gen, lambda: gen(x, t, z)):
        inp = torch.randn(shape)
        timing = side_by_side(lambda c=conv, i=inp: c(i), 4 * args.repeats)
        row = {"in": conv.in_channels, "out": conv.out_channels, "kernel": conv.kernel_size[0],
               "stride": conv.stride[0], "input": list(shape), **timing}
        report["generator_convs_batch1"].append(row)
        print(json.dumps(row), flush=True)
    if args.invert_mesh.is_file():
        report["invert"] = {"mesh": args.invert_mesh.name,
                            **invert_row(args.model, trimesh.load(args.invert_mesh, force="mesh"),
                                         report["bf16_fast_here"])}
        print(json.dumps(report["invert"]), flush=True)
    print("| network | batch | PyTorch's choice (s) | oneDNN (s) | speedup | bf16 (s) |")
    print("|---|---|---|---|---|---|")
    for r in report["networks"]:
        print(f"| {r['network']} | {r['batch']} | {r['pytorch_s']} | {r['onednn_s']} | {r['speedup']} | "
              f"{r.get('bf16_s', '')} |")
    if "invert" in report:
        r = report["invert"]
        print(f"| one invert ({r['mesh']}) | 1 | {r['pytorch_s']} | {r['onednn_s']} | {r['speedup']} | "
              f"{r.get('bf16_s', '')} |")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
