"""Inversion and region-aware manipulation, measured (issue 5's three points) on the bundled model.

    .venv/bin/python benchmarks/bench_manipulation.py [--model PATH] [--pairs 4] [--inversions 4] [--steps 100] \
        [--refine 400] [--real 4] [--pair-refine 0] [--sections ...] [--json OUT] [--strips docs/]

1. Inversion CD/EMD (×10³ / ×10², bbox-normalised, 2048 points) between input and output, encoder only vs
   with shape-guided refinement of z vs refinement of the per-block projections of z (the authors' later
   variant), each sampled from the seed's noise (the paper's setting, ddpm); and encoder only and refined
   projections sampled by DDIM from the shape's own inverted x_T (``noise='inverted'``, the API default).
   On held-out procedural chairs and on real furniture from ../shared.
2. Part replacement of the legs region (everything below A's seat) from B into A, for the three modes
   (direct coefficient swap, no harmonisation, full): CD of the untouched region to A, of the replaced
   region to B, and two boundary-artifact measures: extra connected components, and CD to A∪B's ground
   truth inside a slab around the seam; in both noise modes (seed: ddpm; inverted: ddim).
3. Seconds per job on this CPU for each job type at the API's defaults (read from ``client.contract``
   and the model: invert = 400 refinement steps + DDIM inversion + ddim 50 steps; manipulation = ddim
   50 steps from inverted noise, ΔT 10, 10 harmonisation rounds; generate = the model's default sampler).

With ``strips``, the interpolation strip is measured too: CD of each α's output to A and to B, in both
noise modes (does the path move from A to B?).

``--sections inversion,replacement,seconds,strips`` picks what to run (the first three by default; with
``--strips DIR`` inversion and replacement render their PNG strips, and ``strips`` renders the
interpolate, part-interpolate and part-regenerate strips).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import trimesh

from wavediff.models.data.shapes import make_shape
from wavediff.models.evaluation import chamfer_distance, emd, sample_surface
from wavediff.models.inference import manipulation
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.inference.inversion import code_of_mesh, invert
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation.mesh_io import normalize_mesh
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.regions import parse_region

HOLDOUT = 100_000


def own_code(pipe: Pipeline, mesh: trimesh.Trimesh, refine_steps: int) -> ShapeCode:
    """A ground-truth mesh's code with its x_T, as invert computes it (50 DDIM inversion steps)."""
    return code_of_mesh(pipe, normalize_mesh(mesh), refine_steps)[0]


def gt_mesh(seed: int, res: int):
    return volume_to_mesh(make_shape("chair", seed).tsdf(res))


def cd_emd(a, b) -> tuple[float, float]:
    pa, pb = sample_surface(a, 2048, seed=0), sample_surface(b, 2048, seed=1)
    return chamfer_distance(pa, pb), emd(pa, pb)


def region_cd(mesh, ref, lo: np.ndarray, hi: np.ndarray, n: int = 4096) -> float:
    """Chamfer distance between the parts of two surfaces (or a surface and points) inside [lo, hi]."""
    pa = sample_surface(mesh, n, seed=0)
    pb = ref if isinstance(ref, np.ndarray) else sample_surface(ref, n, seed=1)
    ia = ((pa >= lo) & (pa <= hi)).all(1)
    ib = ((pb >= lo) & (pb <= hi)).all(1)
    if ia.sum() < 10 or ib.sum() < 10:
        return float("nan")
    return chamfer_distance(pa[ia], pb[ib])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--pairs", type=int, default=4, help="Replacement pairs (held-out chairs 2k, 2k+1).")
    ap.add_argument("--inversions", type=int, default=4, help="Held-out procedural chairs to invert.")
    ap.add_argument("--first", type=int, default=0, help="First held-out chair to invert (seed 100000 + first).")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--refine", type=int, default=400)
    ap.add_argument("--real", type=int, default=4)
    ap.add_argument("--delta-t", type=int, default=10)
    ap.add_argument("--harmonize", type=int, default=10)
    ap.add_argument("--json", default=None)
    ap.add_argument("--strips", default=None, help="Folder for PNG strips (interpolation, replacement).")
    ap.add_argument("--sections", default="inversion,replacement,seconds")
    ap.add_argument("--pair-refine", type=int, default=0,
                    help="Refinement steps for the latents of the replacement pairs (0: encoder only, as the "
                         "handles of generated shapes are).")
    ap.add_argument("--real-glob", default="kenney_chair*.glb,kaykit_chair_*.glb",
                    help="Comma-separated globs of real furniture meshes for the inversion rows.")
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    pipe = Pipeline.load(args.model)
    res = pipe.preset.resolution
    report: dict = {"settings": vars(args), "inversion": [], "replacement": {}, "seconds": {}}

    # 1. inversion, with and without refinement
    strip: list = []  # inversion strip: input, encoder only, refined z, refined projections per shape

    def invert_row(name: str, mesh) -> dict:
        row = {"shape": name}
        strip.append(mesh)
        for key, refine, target in (("encoder", 0, "latent"), (f"refined{args.refine}", args.refine, "latent"),
                                    (f"projections{args.refine}", args.refine, "projections")):
            t0 = time.perf_counter()
            code, _, _ = code_of_mesh(pipe, mesh, refine, target, seed=0, with_noise=key != f"refined{args.refine}")
            t_code = time.perf_counter() - t0
            for noise, sampler in (("seed", "ddpm"), ("inverted", "ddim")):
                if code.noise is None and noise == "inverted":
                    continue
                t0 = time.perf_counter()
                out = pipe.generate([0], sampler, args.steps, codes=[code], use_noise=noise == "inverted")[0]
                cd, e = cd_emd(mesh, out.mesh)
                name_ = key if noise == "seed" else f"{key}+inverted"
                row[name_] = {"CD_x1e3": 1e3 * cd, "EMD_x1e2": 1e2 * e, "seconds": t_code + time.perf_counter() - t0}
                strip.append(out.mesh)
        print(json.dumps(row), flush=True)
        return row

    if "inversion" in sections:
        for k in range(args.first, args.first + args.inversions):
            report["inversion"].append(invert_row(f"chair_{HOLDOUT + k}", gt_mesh(HOLDOUT + k, res)))
        furniture = Path(__file__).resolve().parents[2] / "shared" / "meshes" / "furniture"
        if furniture.is_dir():
            from wavediff.models.representation.mesh_io import load_normalized

            real = sorted({f for g in args.real_glob.split(",") for f in furniture.glob(g)})[: args.real]
            for f in real:
                report["inversion"].append(invert_row(f.name, load_normalized(f)))
        if args.strips and strip:
            from wavediff.models.evaluation.render import render_grid, save_png

            labels = ["input", "encoder only", "encoder + own x_T", f"refined z ({args.refine})",
                      f"refined proj. ({args.refine})", "refined proj. + own x_T"]
            save_png(render_grid(strip, cols=6, size=150, labels=labels * (len(strip) // 6)),
                     Path(args.strips) / "inversion.png")

    # 2. part replacement: legs (below A's seat) from B into A
    rows: dict[str, list] = {f"{noise}/{mode}": [] for noise in ("seed", "inverted") for mode in manipulation.MODES}
    for k in range(args.pairs if "replacement" in sections else 0):
        sa, sb = HOLDOUT + 2 * k, HOLDOUT + 2 * k + 1
        a_gt, b_gt = gt_mesh(sa, res), gt_mesh(sb, res)
        seat_lo = make_shape("chair", sa).part_boxes()["seat"][0][1]
        z_a = own_code(pipe, a_gt, args.pair_refine)
        z_b = own_code(pipe, b_gt, args.pair_refine)
        boxes = parse_region([{"min": [-1, -1, -1], "max": [1, seat_lo, 1]}])
        below = (np.array([-1, -1, -1.0]), np.array([1, seat_lo, 1.0]))
        above = (np.array([-1, seat_lo + 0.05, -1.0]), np.array([1, 1, 1.0]))
        seam = (np.array([-1, seat_lo - 0.1, -1.0]), np.array([1, seat_lo + 0.1, 1.0]))
        pa, pb = sample_surface(a_gt, 4096, seed=1), sample_surface(b_gt, 4096, seed=1)
        both = np.concatenate([pa[pa[:, 1] >= seat_lo], pb[pb[:, 1] < seat_lo]])  # A above the seam, B below
        shown = [a_gt, b_gt]
        for key in rows:
            noise, mode = key.split("/")
            t0 = time.perf_counter()
            out = manipulation.part_replace(pipe, z_a, z_b, boxes, seed=0, mode=mode, steps=args.steps,
                                 delta_t=args.delta_t, harmonize=args.harmonize, use_noise=noise == "inverted",
                                 sampler="ddim" if noise == "inverted" else "ddpm")
            dt = time.perf_counter() - t0
            comps = len(out.mesh.split(only_watertight=False))
            rows[key].append({"untouched_to_A_x1e3": 1e3 * region_cd(out.mesh, a_gt, *above),
                               "replaced_to_B_x1e3": 1e3 * region_cd(out.mesh, b_gt, *below),
                               "seam_to_AB_x1e3": 1e3 * region_cd(out.mesh, both, *seam),
                               "extra_components": comps - 1, "seconds": dt})
            print(key, json.dumps(rows[key][-1]), flush=True)
            shown.append(out.mesh)
        if args.strips and k == 0:
            from wavediff.models.evaluation.render import render_grid, save_png

            names = {"full": "full", "no_harmonize": "no harmonisation", "direct": "direct swap"}
            labels = ["A", "B (donor of the legs)"] + [f"{names[key.split('/')[1]]}, {key.split('/')[0]} noise"
                                                       for key in rows]
            save_png(render_grid(shown, cols=len(shown), size=180, labels=labels),
                     Path(args.strips) / "part_replace.png")
    report["replacement"] = {m: {k: float(np.nanmean([r[k] for r in v])) for k in v[0]}
                             for m, v in rows.items() if v}
    if "seconds" in sections:
        report["seconds"] = job_seconds(pipe, res)
    if "strips" in sections and args.strips:
        report["interpolation"] = part_strips(pipe, res, args)
    print(json.dumps({k: report.get(k) for k in ("replacement", "seconds", "interpolation")}, indent=1))
    inv = report["inversion"]
    keys = ("encoder", f"refined{args.refine}", f"projections{args.refine}", "encoder+inverted",
            f"projections{args.refine}+inverted")
    for key in keys if inv else ():
        print(key, "mean CD x1e3", np.mean([r[key]["CD_x1e3"] for r in inv]),
              "mean EMD x1e2", np.mean([r[key]["EMD_x1e2"] for r in inv]))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))


def part_strips(pipe: Pipeline, res: int, args: argparse.Namespace) -> dict:
    """PNG strips of interpolate, part-interpolate (the back, A → B) and part-regenerate (the legs)."""
    from wavediff.models.evaluation.render import render_grid, save_png

    a_mesh, b_mesh = gt_mesh(HOLDOUT + 2, res), gt_mesh(HOLDOUT + 3, res)
    z_a = own_code(pipe, a_mesh, args.pair_refine)
    z_b = own_code(pipe, b_mesh, args.pair_refine)
    kw = dict(steps=args.steps, delta_t=args.delta_t, harmonize=args.harmonize, sampler="ddim", use_noise=True)
    sweep = [0.0, 0.25, 0.5, 0.75, 1.0]
    moved = {}
    for noise, sampler in (("seed", "ddpm"), ("inverted", "ddim")):
        path = manipulation.interpolate(pipe, z_a, z_b, sweep, sampler=sampler, steps=args.steps,
                                        use_noise=noise == "inverted")
        moved[noise] = {"alphas": sweep, "CD_to_A_x1e3": [1e3 * cd_emd(a_mesh, m.mesh)[0] for m in path],
                        "CD_to_B_x1e3": [1e3 * cd_emd(b_mesh, m.mesh)[0] for m in path]}
        print("interpolation", noise, json.dumps(moved[noise]), flush=True)
        name = "interpolation.png" if noise == "inverted" else "interpolation_seed_noise.png"
        save_png(render_grid([a_mesh] + [m.mesh for m in path] + [b_mesh], cols=7, size=160,
                             labels=["A (input)"] + [f"alpha={a}" for a in sweep] + ["B (input)"]),
                 Path(args.strips) / name)
    back = parse_region([{"min": [-1, -0.1, -1], "max": [1, 1, 1]}])  # above the seat: the back (and arms)
    alphas = [0.25, 0.5, 0.75, 1.0]
    mix = manipulation.part_interpolate(pipe, z_a, z_b, back, alphas, **kw)  # the API's default: inverted noise
    save_png(render_grid([a_mesh, b_mesh] + [m.mesh for m in mix], cols=6, size=170,
                         labels=["A", "B"] + [f"back alpha={a}" for a in alphas]),
             Path(args.strips) / "part_interpolate.png")
    legs = parse_region([{"min": [-1, -1, -1], "max": [1, -0.3, 1]}])
    variants = manipulation.part_regenerate(pipe, z_a, legs, 4, seed=1, **kw)
    save_png(render_grid([a_mesh] + [v.mesh for v in variants], cols=5, size=170,
                         labels=["A"] + [f"legs re-generated, seed {v.seed}" for v in variants]),
             Path(args.strips) / "part_regenerate.png")
    return moved


def job_seconds(pipe: Pipeline, res: int) -> dict[str, float]:
    """Seconds per job type at the API's defaults (one job each, on this machine as it is)."""
    from wavediff.client.contract import REFINE_STEPS, InvertRequest, ManipulationRequest, RegionRequest

    gen_sampler = pipe.card.default_sampler
    gen_steps = pipe.sampler_steps[gen_sampler]
    mix, inv = ManipulationRequest(), InvertRequest()  # the defaults a bare request gets
    mix_steps = pipe.sampler_steps[mix.run_sampler()]
    inv_sampler = inv.run_sampler()
    region = RegionRequest.model_fields
    dt, rounds = region["delta_t"].default, region["harmonize"].default
    a_mesh, b_mesh = gt_mesh(HOLDOUT, res), gt_mesh(HOLDOUT + 1, res)
    z_a = own_code(pipe, a_mesh, 0)
    z_b = own_code(pipe, b_mesh, 0)
    boxes = parse_region([{"min": [-1, -1, -1], "max": [1, -0.3, 1]}])
    mixing = dict(steps=mix_steps, delta_t=dt, harmonize=rounds, sampler=mix.run_sampler(),
                  use_noise=mix.noise == "inverted")
    jobs = {
        f"generate ({gen_sampler} {gen_steps})": lambda: pipe.generate([0], gen_sampler, gen_steps),
        f"invert ({inv_sampler} {pipe.sampler_steps[inv_sampler]} + refine {REFINE_STEPS})":
            lambda: invert(pipe, a_mesh, sampler=inv_sampler, steps=pipe.sampler_steps[inv_sampler],
                           refine_steps=REFINE_STEPS, noise=inv.noise),
        "interpolate (5 alphas)": lambda: manipulation.interpolate(
            pipe, z_a, z_b, [0, .25, .5, .75, 1], steps=mix_steps, sampler=mixing["sampler"],
            use_noise=mixing["use_noise"]),
        "part-replace": lambda: manipulation.part_replace(pipe, z_a, z_b, boxes, **mixing),
        "part-interpolate (3 alphas)": lambda: manipulation.part_interpolate(pipe, z_a, z_b, boxes, [.25, .5, .75],
                                                                             **mixing),
        "part-regenerate (n=2)": lambda: manipulation.part_regenerate(pipe, z_a, boxes, 2, **mixing),
    }
    seconds = {}
    for name, fn in jobs.items():
        t0 = time.perf_counter()
        fn()
        seconds[name] = time.perf_counter() - t0
        print(f"{name}: {seconds[name]:.1f} s", flush=True)
    return seconds


if __name__ == "__main__":
    main()
