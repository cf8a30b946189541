"""How well detail predictors map a coarse volume C to its detail volume D, side by side.

    .venv/bin/python benchmarks/eval_detail.py --model models/weights/chair,/tmp/candidate \
        --data data/chair64_holdout,data/armchair64_holdout [--meshes '*chair*'] [--json out.json]

For each model (comma-separated folders) and each prepared held-out set (``wavediff prepare``), the mean
squared error of the predicted D in the networks' units (the trainer's validation loss) and the median
relative L2 error ‖D̂ − D‖ / ‖D‖ per shape; then, for the meshes of ``../shared/meshes/furniture`` matching
the globs (20 real chairs by default, never trained on), the relative L2 error of D per mesh, from the
mesh's own TSDF at the model's grid. It measures the network alone: ``bench_invert_real.py --steps ''
--visible-res 256`` gives what the same D does to the decoded surface (``decoder_visible``).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import statistics
from pathlib import Path

import numpy as np
import torch

from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation import wavelet
from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.tsdf import compute_tsdf

REPO = Path(__file__).resolve().parents[1]
FURNITURE = REPO.parent / "shared" / "meshes" / "furniture"


def errors(pipe: Pipeline, coarse: np.ndarray, detail: np.ndarray) -> tuple[float, np.ndarray]:
    """(MSE in the networks' units, relative L2 per shape) of the predicted D for (B, C, C, C) volumes."""
    p = pipe.preset
    pred = pipe.predict_detail(torch.from_numpy(coarse)[:, None].float() * p.coarse_scale)
    assert pred is not None, "the model has no detail predictor"
    d_hat, d = pred[:, 0].numpy(), detail
    mse = float(np.mean(((d_hat - d) * p.detail_scale) ** 2))
    axes = tuple(range(1, d.ndim))
    rel = np.sqrt(((d_hat - d) ** 2).sum(axes) / np.maximum((d**2).sum(axes), 1e-12))
    return mse, rel


def on_set(pipe: Pipeline, root: str, batch: int = 16) -> dict[str, float]:
    data = CoefficientDataset(root)
    sq, rels = 0.0, []
    for i in range(0, len(data), batch):
        items = [data[j] for j in range(i, min(i + batch, len(data)))]
        mse, rel = errors(pipe, np.stack([c for c, _ in items]), np.stack([d for _, d in items]))
        sq += mse * len(items)
        rels.extend(rel.tolist())
    return {"mse": sq / len(data), "rel_l2_median": statistics.median(rels), "n": len(data)}


def real_pairs(pipe: Pipeline, globs: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    p = pipe.preset
    out = {}
    for path in sorted(FURNITURE.iterdir()):
        if any(fnmatch.fnmatch(path.name.lower(), g) for g in globs):
            tsdf = compute_tsdf(load_normalized(path.read_bytes(), file_type=path.suffix[1:]), p.resolution, p.clip)
            c, d = wavelet.coarse_detail(torch.from_numpy(tsdf)[None, None], p.levels, p.wavelet)
            out[path.name] = (c[0, 0].numpy(), d[0, 0].numpy())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="models/weights/chair", help="comma-separated model folders")
    ap.add_argument("--data", default="", help="comma-separated prepared held-out sets")
    ap.add_argument("--meshes", default="*chair*", help="comma-separated globs ('' skips the real meshes)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    models = [m for m in args.model.split(",") if m]
    pipes = {m: Pipeline.load(m, precision="fp32") for m in models}
    sizes = {(pipe.preset.resolution, pipe.preset.levels) for pipe in pipes.values()}
    if len(sizes) > 1:
        raise SystemExit(f"the models use different grids {sorted(sizes)}; compare models of one grid")
    globs = [g for g in args.meshes.lower().split(",") if g]
    pairs = real_pairs(next(iter(pipes.values())), globs) if globs else {}
    sets = [s for s in args.data.split(",") if s]
    result = {m: {"sets": {s: on_set(pipe, s) for s in sets},
                  "real": {name: float(errors(pipe, c[None], d[None])[1][0]) for name, (c, d) in pairs.items()}}
              for m, pipe in pipes.items()}
    print("| model | " + " | ".join(f"{Path(s).name}: MSE / median rel. L2" for s in sets)
          + (" | real: mean / median / worst rel. L2" if pairs else "") + " |")
    print("|---" * (1 + len(sets) + bool(pairs)) + "|")
    for m, res in result.items():
        cells = [f"{res['sets'][s]['mse']:.6f} / {res['sets'][s]['rel_l2_median']:.3f}" for s in sets]
        if pairs:
            v = list(res["real"].values())
            cells.append(f"{statistics.mean(v):.3f} / {statistics.median(v):.3f} / {max(v):.3f}")
        print(f"| {m} | " + " | ".join(cells) + " |")
    if pairs:
        print("\n| mesh | " + " | ".join(models) + " |\n" + "|---" * (1 + len(models)) + "|")
        for name in pairs:
            print(f"| {name} | " + " | ".join(f"{result[m]['real'][name]:.3f}" for m in models) + " |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
