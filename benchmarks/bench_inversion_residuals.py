"""How far each fixed-point iteration of the DDIM inversion still moves ε̂, per step, per precision.

    .venv/bin/python benchmarks/bench_inversion_residuals.py [--model PATH] [--meshes kenney_chair.glb]
        [--precisions fp32,bf16] [--steps 30] [--iters 4] [--tolerance 0] [--first 0] [--json OUT]

Each mesh of ``../shared/meshes/furniture`` is inverted as an invert job does (code = Enc(C), then
``invert_ddim`` with Anderson acceleration), and every generator call at a step's target time records how
much ε̂ changed since the call before it at that time, relative to its norm: the first number of a step
compares with the ε̂ carried from the step before, the next ones with the iterate before. This is what
the default tolerance (``client.contract.INVERSION_TOLERANCE``) is compared with, so the table shows where
the iterations settle and where they cannot: bf16's rounding leaves a floor under which ε̂ never settles.
``--first K`` stops after K steps (bf16 runs emulated on CPUs without AVX-512 BF16 / AMX, seconds a call).
"""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

import torch

from wavediff.models.diffusion.samplers import invert_ddim
from wavediff.models.errors import Canceled
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation.mesh_io import load_normalized

FURNITURE = Path(__file__).resolve().parents[2] / "shared" / "meshes" / "furniture"


def residuals(pipe: Pipeline, path: Path, steps: int, iters: int, tolerance: float,
              first: int) -> dict[int, list[float]]:
    """Per target time t of the inversion, the relative change of ε̂ at each call after the first."""
    mesh = load_normalized(path.read_bytes(), file_type=path.suffix[1:])
    coarse = pipe.coarse_of_mesh(mesh)
    codes = pipe.codes_of_coarse(coarse * pipe.preset.coarse_scale)
    eps_fn = pipe.eps_fn(codes)
    seen: dict[int, list[float]] = {}
    last: dict[int, torch.Tensor] = {}

    def recorded(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        value = eps_fn(x, t)
        key = int(t[0])
        if key in last:
            seen.setdefault(key, []).append(float((value - last[key]).norm() / value.norm()))
        last[key] = value
        return value

    def stop(stage: str, i: int, total: int) -> bool:
        return not (first and i >= first)

    with contextlib.suppress(Canceled):  # --first
        invert_ddim(recorded, coarse.to(pipe.device) * pipe.preset.coarse_scale, pipe.schedule, steps, stop,
                    fixed_point=iters, depth=1, tolerance=tolerance)
    return seen


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--meshes", default="kenney_chair.glb", help="comma-separated file names")
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--iters", type=int, default=4)
    ap.add_argument("--tolerance", type=float, default=0.0, help="0: every iteration runs, so all are seen")
    ap.add_argument("--first", type=int, default=0, help="stop after this many steps (0: all)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    report: dict = {}
    for precision in args.precisions.split(","):
        pipe = Pipeline.load(args.model, precision=precision)
        for name in args.meshes.split(","):
            seen = residuals(pipe, FURNITURE / name, args.steps, args.iters, args.tolerance, args.first)
            report[f"{precision}/{name}"] = seen
            print(f"{precision} {name}: " + " | ".join(
                f"t={t} " + "/".join(f"{v:.1e}" for v in vals) for t, vals in sorted(seen.items())), flush=True)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
