"""How well a model reconstructs shapes from a point cloud or one image (paper §5.4), beside its ceilings.

    .venv/bin/python benchmarks/eval_reconstruct.py --model models/weights/chair --n 20 \
        --json benchmarks/results/eval_reconstruct_DATE.json --strip docs/reconstruction.png

Inputs, per shape:
- held-out procedural chairs (``--holdout``, seeds never trained on): 2048 surface points clean and with
  Gaussian noise σ = 0.01 (× the 1.8 extent), and renders at two views: yaw 30° pitch 20° (inside the
  training range of pitch 0–45°) and yaw 135° pitch 60° (above it);
- the chairs of ``../shared/meshes/furniture`` (real game assets, never trained on): 2048 points sampled
  from the mesh, and its render at yaw 30° pitch 20°.

Routes (the job's ``noise``), each scored against the ground-truth mesh:
- **none** (the default): Ĉ by the encoder straight through the detail predictor and the inverse pyramid;
- **inverted**: code z = Enc(Ĉ) with x_T by DDIM inversion, DDIM back (``--steps``, 50), as invert does;
- **seed**: z = Enc(Ĉ) only, sampled by DDPM from the seed's noise, the paper's route;
- **oracle z**: the ground truth's own z = Enc(C) from seed noise: the best the paper's route could do with
  this model's codes (how weakly they steer);
- **invert GT** (upper bound): the ground-truth mesh through ``/v1/invert``'s path (DDIM 50).

``--timing K`` instead times the job's work in process (encoder, code, x_T, decoding or sampling, marching
cubes) for routes none and inverted, on K held-out chairs after one warm-up, and prints medians.

Metrics: CD ×10³ (16384 points per surface, meshes normalised to [-0.9, 0.9], as the inversion tables),
EMD ×10² (1024 points, exact) and LFD (``--lfd``, Chen et al.'s descriptors; docs/evaluation.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
FURNITURE = REPO.parent / "shared" / "meshes" / "furniture"
VIEWS = {"view_30_20": (30.0, 20.0), "view_135_60": (135.0, 60.0)}
ROUTES = ("none", "inverted", "seed", "oracle_z", "invert_gt")


def scores(pred: object, gt: object, lfd_of: dict | None) -> dict[str, float]:
    from wavediff.models.evaluation import chamfer_distance, sample_surface
    from wavediff.models.evaluation.distances import paired_distances
    from wavediff.models.representation.mesh_io import normalize_mesh

    a, b = normalize_mesh(pred), normalize_mesh(gt)  # type: ignore[arg-type]
    out = {"CD": 1e3 * float(chamfer_distance(sample_surface(a, 16384, seed=0), sample_surface(b, 16384, seed=1)))}
    pa, pb = sample_surface(a, 1024, seed=2)[None], sample_surface(b, 1024, seed=3)[None]
    out["EMD"] = 1e2 * float(paired_distances(pa, pb, "emd")[0])
    if lfd_of is not None:
        from wavediff.models.evaluation import lfd

        out["LFD"] = float(lfd.lfd_distance(lfd_of["describe"](a), lfd_of["gt"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="models/weights/chair")
    ap.add_argument("--holdout", default="data/chair64_holdout")
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--lfd", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--real", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--strip", type=Path, help="PNG: inputs, reconstructions, ground truth")
    ap.add_argument("--timing", type=int, default=0, help="only time K reconstructions per route and input kind")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.timing:
        timing(args.model, args.timing, args.steps)
        return

    from wavediff.models.data.dataset import CoefficientDataset
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.evaluation import sample_surface
    from wavediff.models.evaluation.render import render_mesh
    from wavediff.models.inference.codes import ShapeCode
    from wavediff.models.inference.inversion import invert
    from wavediff.models.inference.pipeline import Pipeline
    from wavediff.models.inference.reconstruct import reconstruct
    from wavediff.models.representation.mesh_io import load_normalized
    from wavediff.models.representation.meshing import volume_to_mesh
    from wavediff.models.training.recon_data import parse_id

    pipe = Pipeline.load(args.model)
    lfd_env = None
    if args.lfd:
        from contextlib import ExitStack

        from wavediff.models.evaluation import lfd

        tool, stack = lfd.LFDTool.find(), ExitStack()
        env = stack.enter_context(lfd.virtual_display())
        lfd_env = {"describe": lambda m: lfd.describe(m.vertices, m.faces, env, tool)}

    def run(kind: str, data: np.ndarray, gt: object, seed: int) -> dict[str, dict[str, float]]:
        out = {}
        for noise, sampler in (("none", "ddim"), ("inverted", "ddim"), ("seed", "ddpm")):
            t0 = time.perf_counter()
            res = reconstruct(pipe, kind, data, seed=seed, sampler=sampler, steps=args.steps, noise=noise)
            seconds = time.perf_counter() - t0
            out[noise] = {**scores(res.mesh, gt, lfd_env), "s": seconds}
        return out

    rows: list[dict[str, object]] = []
    strip: list[tuple[list[object], str]] = []
    ds = CoefficientDataset(args.holdout)
    for i in range(min(args.n, len(ds))):
        family, s = parse_id(ds.ids[i])
        gt = volume_to_mesh(make_shape(family, s).tsdf(pipe.preset.resolution))
        if lfd_env is not None:
            lfd_env["gt"] = lfd_env["describe"](gt)
        rng = np.random.default_rng(i)
        clean = sample_surface(gt, 2048, seed=rng)
        inputs = {"points_clean": ("points", clean),
                  "points_noisy": ("points", clean + rng.normal(0, 0.018, clean.shape)),
                  **{name: ("image", render_mesh(gt, 128, yaw_deg=y, pitch_deg=p)) for name, (y, p) in VIEWS.items()}}
        row: dict[str, object] = {"shape": ds.ids[i], "set": "procedural"}
        for name, (kind, data) in inputs.items():
            row[name] = run(kind, data, gt, seed=i)
        coarse = torch.from_numpy(np.asarray(ds[i][0]))[None, None]
        oracle = pipe.generate([i], "ddpm", args.steps, codes=[ShapeCode(pipe.encode(coarse)[0].cpu().numpy())])[0]
        row["oracle_z"] = scores(oracle.mesh, gt, lfd_env)
        t0 = time.perf_counter()
        inv = invert(pipe, gt, seed=i, sampler="ddim", steps=args.steps, refine_steps=0)
        seconds = time.perf_counter() - t0
        row["invert_gt"] = {**scores(inv.mesh, gt, lfd_env), "s": seconds}
        rows.append(row)
        if i < 4:
            tiles: list[object] = []
            for name in ("points_noisy", *VIEWS):
                tiles += [inputs[name][1], reconstruct(pipe, inputs[name][0], inputs[name][1], seed=i,
                                                       steps=args.steps).mesh]
            strip.append(([*tiles, gt], ds.ids[i]))
        print(json.dumps({k: v for k, v in row.items()}, default=float)[:400], flush=True)
    if args.real and FURNITURE.is_dir():
        for path in sorted(FURNITURE.glob("*chair*.glb")):
            gt = load_normalized(path.read_bytes(), "glb")
            if lfd_env is not None:
                lfd_env["gt"] = lfd_env["describe"](gt)
            row = {"shape": path.stem, "set": "real"}
            row["points"] = run("points", sample_surface(gt, 2048, seed=0), gt, seed=0)
            row["view_30_20"] = run("image", render_mesh(gt, 128, yaw_deg=30.0, pitch_deg=20.0), gt, seed=0)
            inv = invert(pipe, gt, seed=0, sampler="ddim", steps=args.steps, refine_steps=0)
            row["invert_gt"] = scores(inv.mesh, gt, lfd_env)
            rows.append(row)
            print(json.dumps(row, default=float)[:300], flush=True)
    summary = summarise(rows)
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.write_text(json.dumps({"settings": vars(args) | {"json": str(args.json), "strip": str(args.strip)},
                                         "summary": summary, "rows": rows}, indent=1, default=float))
    if args.strip and strip:
        from wavediff.models.evaluation.render import render_grid, save_png

        items, labels = [], []
        for tiles, name in strip:
            items += tiles
            labels += [f"{name}: noisy points", "from the points", "view 30/20", "from this view", "view 135/60",
                       "from this view", "ground truth"]
        grid = render_grid(items, cols=7, size=150, labels=labels)
        save_png(grid, args.strip)


def timing(model: str, k: int, steps: int) -> None:
    import statistics

    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.evaluation import sample_surface
    from wavediff.models.evaluation.render import render_mesh
    from wavediff.models.inference.pipeline import Pipeline
    from wavediff.models.inference.reconstruct import reconstruct
    from wavediff.models.representation.meshing import volume_to_mesh

    pipe = Pipeline.load(model)
    seconds: dict[tuple[str, str], list[float]] = {}
    for i in range(k + 1):
        gt = volume_to_mesh(make_shape("chair", 100_000 + i).tsdf(pipe.preset.resolution))
        for kind, data in (("points", sample_surface(gt, 2048, seed=i)),
                           ("image", render_mesh(gt, 128, yaw_deg=30.0, pitch_deg=20.0))):
            for noise in ("none", "inverted"):
                t0 = time.perf_counter()
                reconstruct(pipe, kind, data, steps=steps, noise=noise)
                if i:  # the first shape warms up
                    seconds.setdefault((kind, noise), []).append(time.perf_counter() - t0)
    for (kind, noise), v in seconds.items():
        print(f"{kind:7s} noise={noise:9s} median {statistics.median(v):.2f} s ({min(v):.2f}-{max(v):.2f}, n={len(v)})")


def summarise(rows: list[dict[str, object]]) -> dict[str, object]:
    """Mean per (set, input, route, metric)."""
    acc: dict[str, list[float]] = {}
    for row in rows:
        for inp, val in row.items():
            if not isinstance(val, dict):
                continue
            routes = val if all(isinstance(v, dict) for v in val.values()) else {inp: val}
            for route, metrics in routes.items():
                for m, v in metrics.items():
                    acc.setdefault(f"{row['set']}/{inp}/{route}/{m}", []).append(float(v))
    return {k: {"mean": float(np.mean(v)), "median": float(np.median(v)), "n": len(v)} for k, v in sorted(acc.items())}


if __name__ == "__main__":
    main()
