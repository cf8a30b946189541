"""``wavediff generate`` and ``wavediff export-onnx``."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer


def generate_cmd(
    n: int = typer.Option(4, "-n", min=1, max=1000, help="Number of shapes: seeds S..S+N-1."),
    seed: int = typer.Option(0, "--seed", min=0),
    sampler: str | None = typer.Option(None, "--sampler", help="ddpm, ddim or dpmsolver (default: the model's)."),
    steps: int | None = typer.Option(None, "--steps", min=1, max=1000, help="Default: the sampler's."),
    eta: float = typer.Option(0.0, "--eta", help="DDIM η."),
    model: Path | None = typer.Option(None, "--model", help="Checkpoint folder (default: bundled model)."),
    category: str | None = typer.Option(None, "--category", help="Model category (bundled: chair)."),
    device: str = typer.Option("cpu", "--device"),
    fmt: str = typer.Option("glb", "--format", help="glb, obj, ply, stl or off."),
    batch_size: int = typer.Option(8, "--batch-size", min=1),
    detail_backend: str = typer.Option("torch", "--detail-backend", help="torch or onnx."),
    precision: str = typer.Option("auto", "--precision", help="auto (the model's measured default where bf16 is "
                                  "fast), fp32, bf16 autocast of the network forwards, or fp16 autocast (CUDA only)."),
    no_detail: bool = typer.Option(False, "--no-detail", help="Drop the detail predictor (ablation)."),
    out: Path = typer.Option(..., "--out", "-o"),
) -> None:
    """Sample N shapes and write one mesh file plus a JSON sidecar per shape."""
    from wavediff.models.inference.pipeline import BUNDLED, Pipeline
    from wavediff.models.representation.mesh_io import export_mesh

    if model is None and category is not None:
        model = BUNDLED.parent / category
        if not model.is_dir():
            raise typer.BadParameter(f"no bundled model for category {category!r}", param_hint="--category")
    pipe = Pipeline.load(model, device=device, detail_backend=detail_backend, precision=precision)
    sampler = sampler or pipe.preset.default_sampler
    steps = steps or pipe.sampler_steps[sampler]
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(seed, seed + n))
    t_all = time.perf_counter()
    for i in range(0, n, batch_size):
        for shape in pipe.generate(seeds[i:i + batch_size], sampler, steps, eta, use_detail=not no_detail):
            stem = out / f"shape_{shape.seed:06d}"
            stem.with_suffix(f".{fmt}").write_bytes(export_mesh(shape.mesh, fmt))
            sidecar = {"seed": shape.seed, "sampler": sampler, "steps": steps, "eta": eta, "model": pipe.name,
                       "precision": pipe.precision,
                       "detail": not no_detail, "faces": int(len(shape.mesh.faces)),
                       "watertight": bool(shape.mesh.is_watertight), "timings": shape.timings}
            stem.with_suffix(".json").write_text(json.dumps(sidecar, indent=1))
    dt = time.perf_counter() - t_all
    typer.echo(f"wrote {n} shapes to {out} in {dt:.1f} s ({dt / n:.2f} s/shape, {sampler} {steps} steps)")


def export_onnx_cmd(
    model: Path | None = typer.Option(None, "--model", help="Checkpoint folder (default: bundled model)."),
    out: Path = typer.Option(Path("detail.onnx"), "--out", "-o"),
) -> None:
    """Export the detail predictor to ONNX (dynamic batch axis) and check it against torch."""
    import numpy as np
    import onnxruntime as ort
    import torch

    from wavediff.models.inference.onnx import INPUT, export_detail_onnx
    from wavediff.models.inference.pipeline import Pipeline

    pipe = Pipeline.load(model)
    export_detail_onnx(pipe.nets["detail"], pipe.preset.detail_size, out)
    d = pipe.preset.detail_size
    x = torch.randn(2, 1, d, d, d)
    with torch.no_grad():
        ref = pipe.nets["detail"](x).numpy()
    got = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(None, {INPUT: x.numpy()})[0]
    typer.echo(f"wrote {out}; max |onnx - torch| = {float(np.abs(got - ref).max()):.2e}")
