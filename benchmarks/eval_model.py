"""Model-card numbers: generation quality (MMD/COV/1-NNA with CD) vs held-out procedural shapes.

    .venv/bin/python benchmarks/eval_model.py [--model PATH] [--n 80] [--sweep-n 80] \
        [--sweep ddpm:100,ddim:50,dpmsolver:20,dpmsolver:10] [--json OUT] [--gallery docs/gallery.png]

Rows: the default sampler on ``--n`` shapes, meshed with the model's ``join_gaps`` and, where that is not 0,
with the plain zero level set (``--join-sweep``: with each of those values); the same samples decoded
without the detail predictor (the paper's Table 2 ablation); the training set against the held-out set (the
ceiling); with ``--detail-from``, the same samples decoded by other detail predictors; and a sampler sweep
on ``--sweep-n`` shapes (``--sweep-only``: that alone) with seconds per shape.
Held-out shapes are procedural seeds 100000+ (never trained on), training shapes seeds 0+, both meshed from
their exact TSDF at the model's grid. CD only: exact EMD costs ~1 s per pair on this CPU (see
docs/evaluation.md), i.e. hours for these set sizes. Each row also gives the share of shapes that are one
connected piece, strictly and ignoring pieces under ``--min-area`` of the surface
(models/evaluation/connectivity.py).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from wavediff.models.data.shapes import make_shape
from wavediff.models.evaluation import generation_metrics, one_piece_fractions, sample_surface
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation.meshing import volume_to_mesh

HOLDOUT_SEED = 100_000


def family_tsdfs(family: str, seeds: range, resolution: int) -> list[np.ndarray]:
    return [make_shape(family, s).tsdf(resolution) for s in seeds]


DECODINGS = {"exact": "its exact detail D (the representation, no network)",
             "predicted": "the detail predictor", "none": "no detail"}


def decoded_meshes(pipe: Pipeline, tsdfs: list[np.ndarray], detail: str) -> list:
    """Each shape's own coarse volume C through the inverse pyramid with ``detail`` (a key of DECODINGS),
    finer levels dropped: what the representation, and the decoder, keep of a shape. A flaw of generated
    shapes that shows up here too comes from there, not from the generator."""
    import torch

    from wavediff.models.representation import wavelet

    p, out = pipe.preset, []
    for tsdf in tsdfs:
        pyr = wavelet.decompose(torch.from_numpy(tsdf)[None, None], p.levels, p.wavelet)
        if detail == "exact":
            vol = pyr.compact(p.wavelet)[0, 0].numpy()
        else:
            vol = pipe.decode(pyr.coarse * p.coarse_scale, use_detail=detail == "predicted")[0]
        out.append(volume_to_mesh(vol))
    return out


def points_of(meshes: list, seeds: list[int] | range, n_points: int) -> np.ndarray:
    return np.stack([sample_surface(m, n_points, seed=s) for m, s in zip(meshes, seeds, strict=True)])


def generate_points(pipe: Pipeline, seeds: list[int], sampler: str, steps: int, n_points: int, batch: int,
                    keep_no_detail: bool = False, eta: float = 0.0) -> tuple[np.ndarray, float, list, dict[str, list]]:
    """Points and meshes of generated shapes, seconds per shape, and with ``keep_no_detail`` the same
    coarse volumes decoded two more ways: ``plain`` (the zero level set, join_gaps 0) and ``no_detail``
    (without the detail predictor, joined as the served shapes are), their ``volumes`` and scaled ``coarse``."""
    pts, meshes, more = [], [], {"plain": [], "no_detail": [], "volumes": [], "coarse": []}
    seconds = 0.0  # pipe.generate only: the served work, not this benchmark's extra decodes
    for i in range(0, len(seeds), batch):
        t0 = time.perf_counter()
        shapes = pipe.generate(seeds[i:i + batch], sampler, steps, eta=eta)
        seconds += time.perf_counter() - t0
        for shape in shapes:
            pts.append(sample_surface(shape.mesh, n_points, seed=shape.seed))
            meshes.append(shape.mesh)
            if keep_no_detail:
                import torch

                coarse = torch.from_numpy(shape.coarse)[None, None]
                more["coarse"].append(coarse)
                more["volumes"].append(pipe.decode(coarse)[0])
                more["plain"].append(volume_to_mesh(more["volumes"][-1]))
                more["no_detail"].append(pipe.mesh(pipe.decode(coarse, use_detail=False)[0]))
    return np.stack(pts), seconds / len(seeds), meshes, more


def gen_seeds(args: argparse.Namespace, n: int) -> list[int]:
    return list(range(args.seed_offset, args.seed_offset + n))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=None)
    ap.add_argument("--n", type=int, default=80, help="Generated and held-out shapes (the bar is judged at 80 vs 80).")
    ap.add_argument("--sweep-n", type=int, default=80)
    ap.add_argument("--sweep", default="ddpm:100,ddim:50,dpmsolver:20,dpmsolver:10",
                    help="Comma-separated sampler:steps[:eta] (eta: DDIM's noise scale, 0 deterministic, 1 DDPM-like).")
    ap.add_argument("--seed-offset", type=int, default=0,
                    help="Generated shapes use seeds from this one (a fresh draw to confirm a setting chosen on "
                         "the default seeds).")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--json", default=None)
    ap.add_argument("--gallery", default=None)
    ap.add_argument("--sweep-only", action="store_true", help="Only the sweep rows (against --sweep-n references).")
    ap.add_argument("--join-gaps", type=float, default=None,
                    help="Meshing's join_gaps for generated shapes (default: the model's; 0: the zero level set).")
    ap.add_argument("--join-sweep", default="",
                    help="Comma-separated join_gaps values: the default sampler's samples meshed with each.")
    ap.add_argument("--detail-from", default="",
                    help="Comma-separated model folders: the same samples, and the training set's own C, decoded with "
                         "each one's detail predictor (a retrained detail predictor side by side).")
    ap.add_argument("--min-area", type=float, default=0.01,
                    help="The looser one-piece count ignores pieces under this fraction of the surface area.")
    args = ap.parse_args()
    pipe = Pipeline.load(args.model)
    if args.join_gaps is not None:
        pipe.join_gaps = args.join_gaps
    p = pipe.preset
    fam, res = p.category, p.resolution
    rows: list[dict] = []

    def row(name: str, gen: np.ndarray, ref: np.ndarray, meshes: list, **extra: object) -> None:
        m = generation_metrics(gen, ref, metrics=("cd",), normalize="bbox")
        rows.append({"row": name, "n_gen": len(gen), "n_ref": len(ref), **extra,
                     **{k: v for k, v in m.items() if k.endswith("-CD")},
                     **one_piece_fractions(meshes, args.min_area)})
        print(json.dumps(rows[-1]), flush=True)

    n_ref = args.sweep_n if args.sweep_only else args.n
    ref_seeds = range(HOLDOUT_SEED, HOLDOUT_SEED + n_ref)
    ref = points_of([volume_to_mesh(v) for v in family_tsdfs(fam, ref_seeds, res)], ref_seeds, args.points)
    if not args.sweep_only:
        meshes, train_meshes = default_rows(args, pipe, ref, row)
    ref_small = ref[: args.sweep_n]
    for spec in filter(None, args.sweep.split(",")):
        sampler, steps, *eta = spec.split(":")
        g, s, ms, more = generate_points(pipe, gen_seeds(args, args.sweep_n), sampler, int(steps), args.points,
                                         args.batch, keep_no_detail=pipe.join_gaps > 0,
                                         eta=float(eta[0]) if eta else 0.0)
        plain = {"one_piece_plain": one_piece_fractions(more["plain"])["one_piece"]} if more["plain"] else {}
        label = f"sweep {sampler} {steps} steps" + (f", eta {float(eta[0]):g}" if eta else "")
        row(label, g, ref_small, ms, seconds_per_shape=round(s, 3), **plain)
    if args.json:
        Path(args.json).write_text(json.dumps({"model": pipe.name, "preset": p.name, "normalize": "bbox",
                                               "points": args.points, "join_gaps": pipe.join_gaps,
                                               "seed_offset": args.seed_offset,
                                               "precision": pipe.precision, "rows": rows}, indent=1))
    if args.gallery and not args.sweep_only:
        from wavediff.models.evaluation.render import render_grid, save_png

        shown = meshes[:8] + train_meshes[:8]
        labels = [f"generated {k}" for k in range(8)] + [f"training {k}" for k in range(8)]
        save_png(render_grid(shown, cols=8, size=160, labels=labels), args.gallery)
    loose = f"one_piece_ignoring_{args.min_area:g}"
    print(f"| row | n | MMD-CD (x10^3) | COV-CD | 1-NNA-CD | one piece | ignoring < {args.min_area:g} area | s/shape |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['row']} | {r['n_gen']} | {1e3 * r['MMD-CD']:.3f} | {r['COV-CD']:.3f} | {r['1-NNA-CD']:.3f} | "
              f"{r['one_piece']:.3f} | {r[loose]:.3f} | {r.get('seconds_per_shape', '')} |")


def default_rows(args: argparse.Namespace, pipe: Pipeline, ref: np.ndarray,
                 row: Callable[..., None]) -> tuple[list, list]:
    """The ceiling, the decoder rows and the default sampler's rows; returns the generated and the training
    meshes (for the gallery)."""
    p = pipe.preset
    fam, res = p.category, p.resolution
    train_tsdfs = family_tsdfs(fam, range(args.n), res)  # computed once: the ceiling and the decoder rows
    train_meshes = [volume_to_mesh(v) for v in train_tsdfs]
    row("train set vs held-out (ceiling)", points_of(train_meshes, range(args.n), args.points), ref, train_meshes)
    for detail, label in DECODINGS.items():
        dec = decoded_meshes(pipe, train_tsdfs, detail)
        row(f"train set's own C with {label}", points_of(dec, range(args.n), args.points), ref, dec)
    gen, sec, meshes, more = generate_points(pipe, gen_seeds(args, args.n), p.default_sampler, p.default_steps,
                                             args.points, args.batch, keep_no_detail=True)
    row(f"generated, {p.default_sampler} {p.default_steps} steps, join_gaps {pipe.join_gaps:g}", gen, ref, meshes,
        seconds_per_shape=round(sec, 3))
    if pipe.join_gaps > 0:
        row("same samples, plain zero level set (join_gaps 0)", points_of(more["plain"], range(args.n), args.points),
            ref, more["plain"])
    row("generated without detail predictor", points_of(more["no_detail"], range(args.n), args.points), ref,
        more["no_detail"])
    for folder in filter(None, args.detail_from.split(",")):
        other = Pipeline.load(folder, precision=pipe.precision)
        vols = [other.decode(c)[0] for c in more["coarse"]]
        ms = [volume_to_mesh(v, join_gaps=pipe.join_gaps) for v in vols]
        plain = one_piece_fractions([volume_to_mesh(v) for v in vols])["one_piece"]
        row(f"same samples, detail predictor of {folder}", points_of(ms, range(args.n), args.points), ref, ms,
            one_piece_plain=plain)
        dec = decoded_meshes(other, train_tsdfs, "predicted")
        row(f"train set's own C with the detail predictor of {folder}", points_of(dec, range(args.n), args.points),
            ref, dec)
    for value in filter(None, args.join_sweep.split(",")):
        joined = [volume_to_mesh(v, join_gaps=float(value)) for v in more["volumes"]]
        row(f"same samples, join_gaps {float(value):g}", points_of(joined, range(args.n), args.points), ref, joined)
    return meshes, train_meshes


if __name__ == "__main__":
    main()
