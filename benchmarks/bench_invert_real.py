"""How faithfully a model inverts real meshes, and where the error comes from, per mesh.

    .venv/bin/python benchmarks/bench_invert_real.py [--model PATH] [--meshes '*chair*'] [--steps 50,50:2,50:2p,200]
        [--threads 2] [--visible-res 256] [--json benchmarks/results/bench_invert_real_DATE.json]

For each mesh of ``../shared/meshes/furniture`` matching the glob (case-insensitive: 20 chairs by default,
the lounge chairs included), the Chamfer distance to the (normalised)
input, in the invert job's units (CD ×10³ of meshes normalised to [-0.9, 0.9]) but with ``--points`` surface
points (16384; the job's 2048 leave a floor of about 2.7 on these chairs, so no 2048-point CD can show a
faithful inversion), of:

- **sampling floor**: the input against itself, two independent samples: what sampling alone costs;

- **representation**: the mesh's TSDF at the model's grid through the exact pyramid with the finest detail
  dropped, as the model represents shapes; no network involved. The floor for every row below
  (``--also-preset paper`` adds the same at that preset's grid, 256³ with J=3);
- **decoder**: the mesh's own coarse volume C through the detail predictor and the inverse pyramid (with
  ``--visible-res``, also against the visible surface: ``decoder_visible``);
- **inverted, DDIM k**: the invert job (code = Enc(C), x_T by DDIM inversion in k steps, DDIM sampling back
  in k steps, refine_steps 0); the service's default is :data:`SERVICE_STEPS` (``20:2a3x8/1e-3``).
  ``k:f`` adds f fixed-point iterations to each inversion step, Anderson-accelerated as the service runs
  them (column ``ddimk_fpf``); ``k:fp`` runs them plain, without acceleration (``ddimk_fpfp``), ``k:faM``
  at Anderson depth M (default 1), ``k:fxN`` lets the two lowest-noise steps iterate N·f times, and
  ``k:f/tol`` ends a step's iterations once they change ε̂ by less than ``tol`` of its norm (``_toltol``);
  ``*_calls`` counts the generator's forwards, the inversion's and the sampling's.
  Meshed with the model's ``join_gaps`` (``--join-gaps`` overrides it); where that is above 0, the column
  ``ddimk_zero_level`` is the same sample at the zero level set. Smoothed as the model's invert jobs are
  (``invert_mesh_upsample``; ``--mesh-upsample`` overrides it), where ``ddimk_grid_visible`` is the same sample
  meshed on the grid itself (``mesh_upsample=1``); the rows above are all the grid's own surface.

Game assets often hold faces inside the solid (a cushion box sunk into its frame). No signed distance field
can represent those, so every row above pays for them. ``--visible-res N`` adds, per mesh, ``hidden``: the
share of the input's surface samples farther than 0.02 from the zero level set of its own TSDF at N³ (its
visible surface), and the CD of the representation and of each inversion against that visible surface
(columns ``*_visible``), and ``*_exact_detail_visible``: the same sampled coarse volume decoded with the
input's own detail D instead of the detail predictor's, which separates the detail predictor's share of the
error from the inversion's.

``--interior visible`` gives the inversions and the representation rows the TSDF whose inside distances
ignore faces hidden in the solid (``compute_tsdf(..., interior="visible")``; the visible surface itself is
the same either way).

with the seconds of each inversion in this process (the service adds upload, queueing and GLB encoding).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from furniture import FURNITURE, matching, visible_mesh

from wavediff.client.contract import (
    INVERSION_DEPTH,
    INVERSION_ITERS,
    INVERSION_LOW_NOISE_FACTOR,
    INVERSION_TOLERANCE,
    ITERATED_INVERSION_STEPS,
)
from wavediff.models.config import Preset, get_preset
from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.inference.inversion import closer_surface, invert
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation import INTERIORS, wavelet
from wavediff.models.representation.mesh_io import load_normalized
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.tsdf import compute_tsdf
from wavediff.models.representation.upload import volume_of_mesh

POINTS = 2048  # set from --points
# The invert job's default inversion (client.contract), in parse_steps's notation.
SERVICE_STEPS = (f"{ITERATED_INVERSION_STEPS}:{INVERSION_ITERS}a{INVERSION_DEPTH}x{INVERSION_LOW_NOISE_FACTOR}"
                 f"/{INVERSION_TOLERANCE:g}")
STALL_ABOVE = 1e-2  # the change of ε̂ above which ``sR`` counts a stall (docs/inversion_real.md)


def cd_x1e3(a, b) -> float:
    """CD ×10³ between independent surface samples of ``a`` and ``b`` (``cd_x1e3(m, m)`` is the floor that
    sampling alone puts under every row)."""
    return 1e3 * float(chamfer_distance(sample_surface(a, POINTS, seed=0), sample_surface(b, POINTS, seed=1)))


INTERIOR = "faces"  # set from --interior (default: the model's upload_interior)


def pyramid(p: Preset, mesh, tsdf: np.ndarray | None = None) -> tuple[wavelet.Pyramid, np.ndarray]:
    """The mesh's pyramid at the preset's grid (from ``tsdf`` where the caller has it), and its exact
    reconstruction with the finer details dropped."""
    volume = compute_tsdf(mesh, p.resolution, p.clip, INTERIOR) if tsdf is None else tsdf
    pyr = wavelet.decompose(torch.from_numpy(volume)[None, None], p.levels, p.wavelet)
    return pyr, pyr.compact(p.wavelet)[0, 0].numpy()


def ceilings(pipe: Pipeline, mesh, pyr: wavelet.Pyramid, exact: np.ndarray, other: Preset | None,
             visible=None) -> dict[str, float]:
    """CD of the representation alone (also at ``other``'s grid, and against the ``visible`` surface) and of
    the decoder on the mesh's own C."""
    p = pipe.preset
    decoded = volume_to_mesh(pipe.decode(pyr.coarse * p.coarse_scale)[0])
    exact_mesh = volume_to_mesh(exact)
    out = {"representation": cd_x1e3(mesh, exact_mesh), "decoder": cd_x1e3(mesh, decoded)}
    if visible is not None:
        out["representation_visible"] = cd_x1e3(visible, exact_mesh)
        out["decoder_visible"] = cd_x1e3(visible, decoded)
    if other is not None:
        out[f"representation_{other.name}"] = cd_x1e3(mesh, volume_to_mesh(pyramid(other, mesh)[1]))
    return out


def exact_detail_mesh(pipe: Pipeline, coarse_scaled: np.ndarray, pyr: wavelet.Pyramid):
    """A sampled coarse volume decoded with the input's own detail D in place of the detail predictor's: how
    much of an inversion's error is the detail predictor's."""
    p = pipe.preset
    coarse = torch.from_numpy(coarse_scaled)[None, None].float() / p.coarse_scale
    return volume_to_mesh(dataclasses.replace(pyr, coarse=coarse).compact(p.wavelet)[0, 0].numpy())


def grid_mesh(pipe: Pipeline, volume: np.ndarray, surface: np.ndarray):
    """A decoded volume meshed as an invert job does with ``mesh_upsample=1``: the grid's own surface, joined
    only where that is closer to the input's ``surface`` points."""
    mesh = volume_to_mesh(volume, join_gaps=pipe.join_gaps)
    if mesh.metadata.get("iso_level", 0.0) > 0:
        cd = float(chamfer_distance(surface, sample_surface(mesh, len(surface), seed=0)))
        mesh, _ = closer_surface(volume, mesh, cd, surface)
    return mesh


def upload(p: Preset, mesh):
    """What an invert job gets of the mesh: its upload (TSDF with ``--interior``'s inside, and surface
    sample, :class:`MeshVolume`)."""
    return volume_of_mesh(mesh, p.resolution, p.clip, INTERIOR)


def visible_surface(mesh, res: int) -> tuple[object, float]:
    """The zero level set of the mesh's TSDF at ``res``³ (what any SDF of it can show), and the share of the
    mesh's own surface samples farther than 0.02 from it (faces inside the solid)."""
    from scipy.spatial import cKDTree

    visible = visible_mesh(mesh, res)
    d, _ = cKDTree(sample_surface(visible, POINTS, seed=1)).query(sample_surface(mesh, POINTS, seed=0))
    return visible, float(np.mean(d > 0.02))


CALLS = {"n": 0}  # generator forwards so far (count_generator_calls)


def count_generator_calls(pipe: Pipeline) -> None:
    """Count every generator forward in :data:`CALLS` (column ``*_calls``: the inversion's and the
    sampling's)."""
    forward = pipe.eps

    def counted(*args: object, **kwargs: object) -> torch.Tensor:
        CALLS["n"] += 1
        return forward(*args, **kwargs)

    pipe.eps = counted  # type: ignore[method-assign]


@dataclasses.dataclass(frozen=True)
class InversionSpec:
    """One inversion row: DDIM steps, fixed-point iterations per step, their Anderson depth (0: plain), the
    factor on the iterations of the two lowest-noise steps, the tolerance, the stall factor (0: none) and the
    change above which a stall counts, and the row's column name."""

    steps: int
    fixed_point: int
    depth: int
    low_noise_factor: int
    tolerance: float
    stall: float
    stall_above: float
    name: str

    def apply(self, pipe: Pipeline) -> None:
        """Make ``pipe``'s invert jobs run this inversion (its fixed-point count is passed per job)."""
        pipe.iterated_noise_steps, pipe.noise_tolerance = self.steps, self.tolerance
        pipe.noise_depth, pipe.noise_low_noise_factor = self.depth, self.low_noise_factor
        pipe.noise_stall, pipe.noise_stall_above = self.stall, self.stall_above


def parse_steps(spec: str) -> list[InversionSpec]:
    """``"50,50:2,50:2p,30:4/1e-3,30:4a3x4/1e-3"`` → one :class:`InversionSpec` per inversion row. After the
    iteration count ``f``: ``p`` runs them plain, without acceleration, ``aM`` Anderson-accelerates them at
    depth M (unset: depth 1), ``xN`` lets the two lowest-noise steps iterate N times as long (unset: 1),
    ``sR`` ends a step's iterations once two of them shrink ε̂'s change, while above :data:`STALL_ABOVE`, by
    less than a factor R (``sR@F``: while above F; unset: never, as the service runs);
    ``/tol`` ends a step's iterations once they change ε̂ by less than that fraction."""
    out = []
    for item in filter(None, spec.split(",")):
        item, _, tol = item.partition("/")
        k, _, f = item.partition(":")
        match = re.fullmatch(r"(\d*)(p|a\d+)?(x\d+)?(s[\d.]+(?:@[\d.e-]+)?)?", f)
        if match is None:
            raise SystemExit(f"bad --steps item {item!r}: expected k[:f[p|aM][xN][sR[@F]]][/tol]")
        count, mix, factor, stall = match.groups()
        depth = 0 if mix == "p" else int(mix[1:]) if mix else 1
        ratio, _, above = stall[1:].partition("@") if stall else ("0", "", "0")
        name = f"ddim{k}" + (f"_fp{count}{mix or ''}{factor or ''}{stall or ''}" if count and int(count) else "")
        out.append(InversionSpec(int(k), int(count or 0), depth, int(factor[1:]) if factor else 1,
                                 float(tol or 0.0), float(ratio), float(above) if above else STALL_ABOVE,
                                 name + (f"_tol{tol}" if tol else "")))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--meshes", default="*chair*", help="comma-separated globs")
    ap.add_argument("--steps", default="50,200",
                    help="Inversion rows: DDIM step counts, each optionally ':f' fixed-point iterations per step.")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--points", type=int, default=16384,
                    help="Surface points per CD (the job's own CD, also recorded, uses 2048: a floor ~8x higher).")
    ap.add_argument("--also-preset", default=None,
                    help="Also the representation column at this preset's grid (e.g. paper: 256³, J=3).")
    ap.add_argument("--join-gaps", type=float, default=None,
                    help="Meshing's join_gaps for the inversion rows (default: the model's; 0: the zero level set).")
    ap.add_argument("--visible-res", type=int, default=0,
                    help="Also measure against the input's visible surface: its TSDF's zero level set at this grid.")
    ap.add_argument("--precision", default="auto",
                    help="fp32, bf16 (emulated, seconds a call, on CPUs without AVX-512 BF16 / AMX) or auto")
    ap.add_argument("--interior", choices=INTERIORS, default=None,
                    help="The input TSDF's inside distances: to the nearest face or to the visible surface, "
                         "ignoring faces hidden in the solid (compute_tsdf's interior; default: the model's "
                         "upload_interior, as the service converts uploads).")
    ap.add_argument("--mesh-upsample", type=int, default=None,
                    help="The inversions' surface from the field's cubic spline at this many times the grid "
                         "(default: the model's invert_mesh_upsample, as invert jobs mesh; 1: the grid's own).")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    global POINTS, INTERIOR
    torch.set_num_threads(args.threads)
    pipe = Pipeline.load(args.model, precision=args.precision)
    POINTS, INTERIOR = args.points, args.interior or pipe.preset.upload_interior
    count_generator_calls(pipe)
    if args.join_gaps is not None:
        pipe.join_gaps = args.join_gaps
    paths = matching(args.meshes)
    if not paths:
        raise SystemExit(f"no meshes match {args.meshes!r} in {FURNITURE}")
    other = get_preset(args.also_preset) if args.also_preset else None
    steps = parse_steps(args.steps)  # "" measures the ceilings only
    upsample = pipe.preset.invert_mesh_upsample if args.mesh_upsample is None else args.mesh_upsample
    if steps:  # warm-up
        invert(pipe, paths[0].read_bytes(), file_type=paths[0].suffix[1:], steps=steps[0].steps, refine_steps=0)
    rows = []
    for path in paths:
        mesh = load_normalized(path.read_bytes(), file_type=path.suffix[1:])
        visible, hidden = visible_surface(mesh, args.visible_res) if args.visible_res else (None, None)
        job_input = upload(pipe.preset, mesh)  # once per mesh, as the TSDF of the pyramid below
        pyr, exact = pyramid(pipe.preset, mesh, job_input.tsdf)
        row: dict = {"mesh": path.name, "sampling_floor": cd_x1e3(mesh, mesh),
                     **ceilings(pipe, mesh, pyr, exact, other, visible),
                     **({"hidden": hidden} if visible is not None else {})}
        for spec in steps:
            spec.apply(pipe)
            col = spec.name
            t0, calls = time.perf_counter(), CALLS["n"]
            res = invert(pipe, job_input, steps=spec.steps, refine_steps=0, fixed_point=spec.fixed_point,
                         mesh_upsample=upsample)
            row[f"{col}_s"] = time.perf_counter() - t0
            row[f"{col}_calls"] = CALLS["n"] - calls
            row[col], row[f"{col}_job_cd"] = cd_x1e3(mesh, res.mesh), 1e3 * res.chamfer
            row[f"{col}_iso_level"] = res.mesh.metadata.get("iso_level", 0.0)
            if visible is not None:
                row[f"{col}_visible"] = cd_x1e3(visible, res.mesh)
                if res.coarse is not None:  # the same sample decoded with the input's own detail D
                    row[f"{col}_exact_detail_visible"] = cd_x1e3(visible, exact_detail_mesh(pipe, res.coarse, pyr))
            grid = upsample > 1 and visible is not None
            if res.coarse is not None and (pipe.join_gaps > 0 or grid):  # the same sample, decoded again
                volume = pipe.decode(torch.from_numpy(res.coarse)[None, None])[0]
                if pipe.join_gaps > 0:  # at the zero level set
                    row[f"{col}_zero_level"] = cd_x1e3(mesh, volume_to_mesh(volume))
                if grid:  # meshed on the grid itself
                    row[f"{col}_grid_visible"] = cd_x1e3(visible, grid_mesh(pipe, volume, job_input.surface))
        rows.append(row)
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    names = [spec.name for spec in steps]
    cols = ["sampling_floor", *(["representation_" + other.name] if other else []), "representation", "decoder",
            *[c for c in ("hidden", "representation_visible", "decoder_visible") if c in rows[0]],
            *[c for col in names
              for c in (col, f"{col}_zero_level", f"{col}_visible", f"{col}_grid_visible",
                        f"{col}_exact_detail_visible") if c in rows[0]]]
    summary = {c: {"mean": statistics.mean(r[c] for r in rows), "median": statistics.median(r[c] for r in rows),
                   "worst": max(r[c] for r in rows)} for c in cols}
    print("\n| mesh | " + " | ".join(cols) + " | " + " | ".join(f"s ({col})" for col in names) + " |")
    print("|---" * (1 + len(cols) + len(steps)) + "|")
    for r in rows:
        print(f"| {r['mesh']} | " + " | ".join(f"{r[c]:.2f}" for c in cols) + " | "
              + " | ".join(f"{r[f'{col}_s']:.1f}" for col in names) + " |")
    for stat in ("mean", "median", "worst"):
        print(f"| **{stat}** | " + " | ".join(f"{summary[c][stat]:.2f}" for c in cols) + " |" + " |" * len(steps))
    if args.json:
        args.json.write_text(json.dumps({"model": pipe.name, "version": pipe.preset.version,
                                         "precision": pipe.precision, "join_gaps": pipe.join_gaps,
                                         "threads": args.threads, "points": POINTS,
                                         "visible_res": args.visible_res, "steps": args.steps,
                                         "mesh_upsample": upsample,
                                         "rows": rows, "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
