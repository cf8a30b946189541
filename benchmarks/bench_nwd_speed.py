"""Speed of the authors' architectures at 256³ on this CPU, measured side by side in one run.

    .venv/bin/python benchmarks/bench_nwd_speed.py [--official-src WG_DIR] [--threads 2] [--json OUT]

Weights' values do not change speed, so random-init networks of the paper's size serve (31 M-parameter
generator, 68 M detail predictor). Reports, each measured here:
- one generator forward (46³, batch 1): ours in fp32, in bf16 autocast, channels-last; the authors'
  ``UNetModel`` on the same input (with ``--official-src``), so the ratio holds on any machine;
- the detail predictor (76³): torch fp32, bf16, onnxruntime;
- the bf16 drift: max |Δε̂| and |ΔD| against fp32, and the Chamfer distance between the fp32 and the bf16
  meshes of the same seed;
- seconds per shape end to end (noise → C → D → inverse wavelet → marching cubes → GLB) for DPM-Solver++
  20, DDIM 50 and DDPM 100. Random weights give a noise field whose surface has millions of triangles, so
  the meshing + GLB stage is timed on a real chair's 256³ TSDF (what a trained model's output resembles);
- the peak RSS of a process holding the model after one shape.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from bench_onnx import bench  # best of N after a warm-up (the machine is shared)

from wavediff.models.config import get_preset
from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.inference.pipeline import Pipeline, serving_layout
from wavediff.models.nn.checkpoint import build_networks
from wavediff.models.nn.networks import detail_input
from wavediff.models.representation.mesh_io import export_mesh, load_normalized
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf

REPO = Path(__file__).resolve().parents[1]
CHAIR = REPO.parent / "shared" / "meshes" / "furniture" / "kenney_chair.glb"
RUNS = (("dpmsolver", 20), ("ddim", 50), ("ddpm", 100))


def random_pipeline(precision: str) -> Pipeline:
    torch.manual_seed(0)
    return Pipeline(get_preset("nwd"), build_networks(get_preset("nwd")), precision=precision, name="nwd-random")


def official_unet(src: Path) -> torch.nn.Module:
    """The authors' generator at the paper's configuration, from their clone (see parity_nwd.py)."""
    import importlib

    from parity_nwd import UNET, authors_tree  # the parity harness owns the stand-ins their imports need

    with authors_tree(src):
        return importlib.import_module("models.module.diffusion_network").UNetModel(**UNET).eval()


def forwards(pipe: Pipeline, bf16: Pipeline, official: torch.nn.Module | None, repeats: int) -> dict:
    g = torch.Generator().manual_seed(1)
    x = torch.randn(1, 1, 46, 46, 46, generator=g)
    t = torch.tensor([500])
    out: dict[str, float] = {}
    with torch.inference_mode():
        for fmt, suffix in ((torch.contiguous_format, ""), (torch.channels_last_3d, "_channels_last")):
            xf = x.contiguous(memory_format=fmt)
            for p in (pipe, bf16):
                p.set_layout(fmt)
                out[f"ours_{p.precision}{suffix}_s"] = bench(lambda p=p, xf=xf: p.eps(xf, t), repeats)
        for p in (pipe, bf16):  # back to the layout each pipeline serves in
            p.set_layout(serving_layout(p.device, p.precision))
        if official is not None:
            official.eval()
            out["authors_fp32_s"] = bench(lambda: official(x, t), repeats)
            out["authors_over_ours_fp32"] = out["authors_fp32_s"] / out["ours_fp32_s"]
            out["authors_fp32_over_ours_bf16"] = out["authors_fp32_s"] / out["ours_bf16_channels_last_s"]
        ref, low = pipe.eps(x, t), bf16.eps(x, t)
    out["bf16_max_abs_eps_diff"] = float((ref - low).abs().max())
    out["eps_std"] = float(ref.std())
    return out


def detail(pipe: Pipeline, bf16: Pipeline, repeats: int) -> dict:
    c = torch.randn(1, 1, 46, 46, 46, generator=torch.Generator().manual_seed(2))
    out: dict[str, float] = {}
    with torch.inference_mode():
        out["torch_fp32_s"] = bench(lambda: pipe.predict_detail(c), repeats)
        out["torch_bf16_s"] = bench(lambda: bf16.predict_detail(c), repeats)
        ref, low = pipe.predict_detail(c), bf16.predict_detail(c)
    assert ref is not None and low is not None
    out["bf16_max_abs_diff"] = float((ref - low).abs().max())
    out["detail_std"] = float(ref.std())
    with tempfile.TemporaryDirectory() as tmp:
        from wavediff.models.inference.onnx import detail_session, export_detail_onnx

        path = export_detail_onnx(pipe.nets["detail"], pipe.preset.detail_size, Path(tmp) / "detail.onnx")
        session = detail_session(pipe.nets["detail"], pipe.preset.detail_size, path=path)
        x = detail_input(c, pipe.preset.detail_size).numpy()
        out["onnx_fp32_s"] = bench(lambda: session.run(None, {"coarse_up": x}), repeats)
    return out


def meshing_on_a_real_chair() -> dict:
    """Marching cubes + GLB export of a 256³ chair TSDF: the meshing cost of a trained model's shape."""
    if not CHAIR.is_file():
        return {"skipped": f"{CHAIR} not present"}
    sdf = compute_tsdf(load_normalized(CHAIR), 256, 0.1)
    t0 = time.perf_counter()
    mesh = volume_to_mesh(sdf)
    glb = export_mesh(mesh, "glb")
    return {"seconds": time.perf_counter() - t0, "faces": len(mesh.faces), "glb_bytes": len(glb)}


def end_to_end(pipe: Pipeline, mesh_s: float, runs: tuple[tuple[str, int], ...] = RUNS) -> dict:
    """Sampling and detail + inverse wavelet timed by the pipeline; meshing taken from the real chair."""
    rows = {}
    for sampler, steps in runs:
        c = pipe.preset.coarse_size
        t0 = time.perf_counter()
        coarse = pipe.sample_coarse([0], sampler, steps)
        t1 = time.perf_counter()
        volume = pipe.decode(coarse)
        t2 = time.perf_counter()
        assert volume.shape == (1, 256, 256, 256) and coarse.shape == (1, 1, c, c, c)
        rows[f"{sampler}{steps}"] = {"sampling_s": t1 - t0, "detail_and_inverse_wavelet_s": t2 - t1,
                                     "meshing_glb_s": mesh_s, "total_s": t2 - t0 + mesh_s}
        print(f"  {pipe.precision} {sampler} {steps}: {rows[f'{sampler}{steps}']['total_s']:.1f} s", flush=True)
    return rows


def drift(pipe: Pipeline, bf16: Pipeline) -> dict:
    """bf16 against fp32 from the same seed (DPM-Solver++ 20): the coarse volumes' relative L2 difference
    beside that between two seeds (the scale of a real change), and the meshes' Chamfer distance."""
    runs = {(p.precision, seed): p.sample_coarse([seed], "dpmsolver", 20) for p, seed in ((pipe, 0), (bf16, 0),
                                                                                          (pipe, 1))}
    ref = runs[("fp32", 0)]
    rel = lambda other: float((other - ref).norm() / ref.norm())  # noqa: E731
    meshes = [volume_to_mesh(p.decode(runs[(p.precision, 0)])[0]) for p in (pipe, bf16)]
    cd = chamfer_distance(*(sample_surface(m, 2048, seed=0) for m in meshes))
    return {"coarse_rel_l2_bf16_vs_fp32": rel(runs[("bf16", 0)]),
            "coarse_rel_l2_seed0_vs_seed1": rel(runs[("fp32", 1)]), "mesh_chamfer_bf16_vs_fp32": float(cd)}


def peak_rss_mb(precision: str, tmp: Path) -> float:
    """Peak RSS (VmHWM, which starts afresh at exec) of a new process that loads the model folder and
    generates one shape with DPM-Solver++ 20: what a worker holding the model needs."""
    folder = tmp / "model"
    if not folder.is_dir():
        random_pipeline("fp32").save(folder)
    code = ("from wavediff.models.inference.pipeline import Pipeline; "
            f"p = Pipeline.load({str(folder)!r}, precision={precision!r}); "
            "p.decode(p.sample_coarse([0], 'dpmsolver', 20)); "
            "print(next(l for l in open('/proc/self/status') if l.startswith('VmHWM')).split()[1])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp)
    return int(out.stdout.split()[-1]) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--official-src", type=Path, help="A clone of edward1997104/Wavelet-Generation.")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--no-e2e", action="store_true", help="Skip the end-to-end runs (minutes).")
    ap.add_argument("--all-fp32", action="store_true", help="End to end in fp32 for every sampler, not only "
                    "DPM-Solver++ 20 (about 9 more minutes on 2 cores).")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    pipe, bf16 = random_pipeline("fp32"), random_pipeline("bf16")
    report: dict = {"torch": torch.__version__, "threads": args.threads}
    official = official_unet(args.official_src) if args.official_src else None
    report["generator_forward"] = forwards(pipe, bf16, official, args.repeats)
    print("generator forward", json.dumps(report["generator_forward"]), flush=True)
    report["detail"] = detail(pipe, bf16, args.repeats)
    print("detail", json.dumps(report["detail"]), flush=True)
    report["meshing_real_chair"] = meshing_on_a_real_chair()
    print("meshing", json.dumps(report["meshing_real_chair"]), flush=True)
    if not args.no_e2e:
        mesh_s = float(report["meshing_real_chair"].get("seconds", 0.0))
        report["end_to_end"] = {"bf16": end_to_end(bf16, mesh_s),
                                "fp32": end_to_end(pipe, mesh_s, RUNS if args.all_fp32 else RUNS[:1])}
        report["bf16_drift"] = drift(pipe, bf16)
    with tempfile.TemporaryDirectory() as tmp:
        report["peak_rss_mb"] = {p: peak_rss_mb(p, Path(tmp)) for p in ("fp32", "bf16")}
    report["this_process_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(report, indent=1))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
