"""``wavediff evaluate``: generation (MMD/COV/1-NNA), inversion (CD/EMD/LFD) and novelty reports.

Each command reads folders of meshes (sampled) or point clouds (used as stored), prints a table in the
paper's display units (CD × 10³, EMD × 10², COV and 1-NNA in %) and writes JSON in raw units (COV and
1-NNA as fractions). Conventions: docs/evaluation.md. Heavy modules are imported inside the commands.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from wavediff.models.evaluation.io import ShapeSet
    from wavediff.models.evaluation.lfd import Descriptor

app = typer.Typer(help="Measure generation, inversion and novelty (conventions: docs/evaluation.md).",
                  no_args_is_help=True, rich_markup_mode=None)  # help as written (wavediff/cli/__init__.py)

SCALE = {"CD": 1e3, "EMD": 1e2, "LFD": 1.0}  # display units of the tables (JSON stays raw)
UNIT = {"CD": "x10^3", "EMD": "x10^2", "LFD": "raw"}
CD_CONVENTION = "mean_i min_j |a_i-b_j|^2 + mean_j min_i |a_i-b_j|^2 (squared Euclidean, sum of both means)"
EMD_CONVENTION = "exact: min over bijections of mean_i |a_i-b_phi(i)| (Euclidean), POT network simplex"
LFD_CONVENTION = ("Chen et al. 2003: descriptors by 3DAlignment v1.8 (PyPI light-field-distance 0.0.9), "
                  "matched as the original GroundTruth v1.8 does (min over 10x10 light fields and 60 rotations)")
TIE_RULE = "argmin ties go to the lowest index; 1-NNA union ordered reference first, then generated"


def _metric_list(text: str, allowed: tuple[str, ...] = ("cd", "emd", "lfd")) -> list[str]:
    chosen = [m.strip().lower() for m in text.split(",") if m.strip()]
    bad = [m for m in chosen if m not in allowed]
    if bad or not chosen:
        raise typer.BadParameter(f"unknown metric(s) {bad or text!r}; use a comma-separated list of "
                                 f"{', '.join(allowed)}", param_hint="--metrics")
    return list(dict.fromkeys(chosen))


def _descriptors(paths: list[Path], workers: int, progress: bool, hint: str) -> list[Descriptor]:
    """LFD descriptors of mesh files, with the tool's or the files' problem as a usage error."""
    from wavediff.models.evaluation.lfd import LFDUnavailable, describe_files

    try:
        return describe_files(paths, workers=workers, progress=progress)
    except (LFDUnavailable, ValueError) as exc:
        raise typer.BadParameter(str(exc), param_hint=hint) from exc


def _normalize(text: str) -> str:
    if text not in ("bbox", "sphere", "none"):
        raise typer.BadParameter(f"{text!r} is not one of bbox, sphere, none", param_hint="--normalize")
    return text


def _write_json(path: Path | None, payload: dict[str, object]) -> None:
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2))
    typer.echo(f"wrote {path}")


def _load(folder: Path, points: int, seed: int, stream: str, workers: int, progress: bool) -> ShapeSet:
    from wavediff.models.evaluation.io import STREAMS, load_shape_folder

    try:
        return load_shape_folder(folder, points, seed, STREAMS[stream], workers=workers, progress=progress)
    except (ValueError, FileNotFoundError) as exc:
        raise typer.BadParameter(str(exc), param_hint=f"--{stream}") from exc


def _pairs_estimate(n_g: int, n_r: int) -> int:
    return n_g * n_r + n_g * (n_g - 1) // 2 + n_r * (n_r - 1) // 2


GENERATED = typer.Option(..., "--generated", exists=True, file_okay=False, help="Folder of generated shapes.")
POINTS = typer.Option(2048, "--points", min=1, help="Points sampled per mesh (point files are used as is).")
NORMALIZE = typer.Option("bbox", "--normalize", help="Per-shape normalisation: bbox | sphere | none.")
SEED = typer.Option(0, "--seed", min=0, help="Sampling seed (a file's sample depends on seed, folder, name).")
WORKERS = typer.Option(1, "--workers", min=1, help="Processes for loading, KD-tree CD and EMD.")
BACKEND = typer.Option("auto", "--backend", help="CD backend: auto | kdtree | torch.")
DEVICE = typer.Option("cpu", "--device", help="torch device for the torch CD backend (e.g. cuda).")
PROGRESS = typer.Option(True, "--progress/--no-progress", help="tqdm bars with ETA on stderr.")


@app.command("generation")
def generation_cmd(
    generated: Path = GENERATED,
    reference: Path = typer.Option(..., "--reference", exists=True, file_okay=False,
                                   help="Folder of reference (test-set) shapes."),
    points: int = POINTS,
    metrics: str = typer.Option("cd", "--metrics", help="Comma-separated: cd, emd (EMD is ~1 s per pair), lfd "
                                "(meshes only; 0.5 s per shape, then 2 ms per pair)."),
    normalize: str = NORMALIZE,
    seed: int = SEED,
    workers: int = WORKERS,
    backend: str = BACKEND,
    device: str = DEVICE,
    json_out: Path | None = typer.Option(None, "--json", dir_okay=False, help="Write the results here."),
    progress: bool = PROGRESS,
) -> None:
    """MMD, COV and 1-NNA (PointFlow protocol) between a generated and a reference folder."""
    from wavediff.models.evaluation.metrics import generation_metrics

    chosen, normalize = _metric_list(metrics), _normalize(normalize)
    gen = _load(generated, points, seed, "generated", workers, progress)
    ref = _load(reference, points, seed, "reference", workers, progress)
    n_pairs = _pairs_estimate(len(gen), len(ref))
    typer.echo(f"{len(gen)} generated vs {len(ref)} reference, {gen.points.shape[1]}/{ref.points.shape[1]} "
               f"points, normalize={normalize}: {n_pairs} pairs per metric", err=True)
    point_metrics = [m for m in chosen if m != "lfd"]
    try:
        result = generation_metrics(gen.points, ref.points, point_metrics, normalize, workers=workers,
                                    backend=backend, device=device, progress=progress) if point_metrics else {}
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    if "lfd" in chosen:
        from wavediff.models.evaluation.lfd import pairwise_lfd
        from wavediff.models.evaluation.metrics import metrics_from_distances

        dg = _descriptors(gen.paths, workers, progress, "--generated")
        dr = _descriptors(ref.paths, workers, progress, "--reference")
        result.update(metrics_from_distances(pairwise_lfd(dg, dr), pairwise_lfd(dg), pairwise_lfd(dr), "LFD"))
    names = [m.upper() for m in chosen]
    typer.echo(f"{'':<10}" + "".join(f"{f'{n} ({UNIT[n]})':>14}" for n in names))
    typer.echo(f"{'MMD':<10}" + "".join(f"{result[f'MMD-{n}'] * SCALE[n]:>14.4f}" for n in names))
    typer.echo(f"{'COV (%)':<10}" + "".join(f"{result[f'COV-{n}'] * 100:>14.2f}" for n in names))
    typer.echo(f"{'1-NNA (%)':<10}" + "".join(f"{result[f'1-NNA-{n}'] * 100:>14.2f}" for n in names))
    settings = {
        "generated": str(generated), "reference": str(reference), "n_generated": len(gen),
        "n_reference": len(ref), "points": int(gen.points.shape[1]), "sampled_points": points,
        "normalize": normalize, "seed": seed, "metrics": names, "cd": CD_CONVENTION, "emd": EMD_CONVENTION,
        "lfd": LFD_CONVENTION, "ties": TIE_RULE,
        "units": "MMD raw (CD in squared units); COV and 1-NNA fractions in [0, 1]",
    }
    _write_json(json_out, {**result, "settings": settings})


@app.command("inversion")
def inversion_cmd(
    inputs: Path = typer.Option(..., "--inputs", exists=True, file_okay=False, help="Folder of inputs."),
    outputs: Path = typer.Option(..., "--outputs", exists=True, file_okay=False,
                                 help="Folder of reconstructions, paired with inputs by file stem."),
    points: int = POINTS,
    metrics: str = typer.Option("cd,emd", "--metrics", help="Comma-separated: cd, emd, lfd (meshes only)."),
    normalize: str = NORMALIZE,
    seed: int = SEED,
    workers: int = WORKERS,
    json_out: Path | None = typer.Option(None, "--json", dir_okay=False, help="Write the results here."),
    progress: bool = PROGRESS,
) -> None:
    """CD, EMD and LFD between each input and its reconstruction (pairs by file stem)."""
    import numpy as np

    from wavediff.models.evaluation.metrics import inversion_metrics

    chosen, normalize = _metric_list(metrics), _normalize(normalize)
    a = _load(inputs, points, seed, "inputs", workers, progress)
    b = _load(outputs, points, seed, "outputs", workers, progress)
    common = sorted(set(a.names) & set(b.names))
    if not common:
        raise typer.BadParameter("no file stem appears in both --inputs and --outputs")
    unmatched = {"inputs": sorted(set(a.names) - set(common)), "outputs": sorted(set(b.names) - set(common))}
    if unmatched["inputs"] or unmatched["outputs"]:
        typer.echo(f"unpaired (skipped): {unmatched}", err=True)
    ia, ib = [a.names.index(n) for n in common], [b.names.index(n) for n in common]
    point_metrics = [m for m in chosen if m != "lfd"]
    try:
        per = inversion_metrics(a.points[ia], b.points[ib], point_metrics, normalize, workers=workers,
                                progress=progress) if point_metrics else {}
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    if "lfd" in chosen:
        from wavediff.models.evaluation.lfd import lfd_distance

        da = _descriptors([a.paths[i] for i in ia], workers, progress, "--inputs")
        db = _descriptors([b.paths[i] for i in ib], workers, progress, "--outputs")
        per["LFD"] = np.array([lfd_distance(x, y) for x, y in zip(da, db, strict=True)], dtype=np.float64)
    typer.echo(f"{len(common)} pairs, normalize={normalize}")
    typer.echo(f"{'':<12}{'mean':>12}{'median':>12}{'max':>12}")
    summary: dict[str, object] = {}
    for name, vals in per.items():
        s = SCALE[name]
        label = f"{name} ({UNIT[name]})"
        typer.echo(f"{label:<12}{vals.mean() * s:>12.4f}{np.median(vals) * s:>12.4f}{vals.max() * s:>12.4f}")
        summary[name] = float(vals.mean())
        summary[f"{name}-median"] = float(np.median(vals))
    settings = {"inputs": str(inputs), "outputs": str(outputs), "n_pairs": len(common), "points": points,
                "normalize": normalize, "seed": seed, "cd": CD_CONVENTION, "emd": EMD_CONVENTION,
                "lfd": LFD_CONVENTION, "units": "raw (CD in squared units)"}
    per_shape = {n: {m: float(per[m][k]) for m in per} for k, n in enumerate(common)}
    _write_json(json_out, {**summary, "per_shape": per_shape, "unmatched": unmatched, "settings": settings})


@app.command("novelty")
def novelty_cmd(
    generated: Path = GENERATED,
    train: Path = typer.Option(..., "--train", exists=True, file_okay=False, help="Training-set folder."),
    out: Path = typer.Option(..., "--out", file_okay=False, help="Folder for novelty.json and the PNGs."),
    metrics: str = typer.Option("cd", "--metrics", help="Comma-separated: cd, lfd (meshes only); the first "
                                "fills the top-level report, each other gets its own block and PNGs."),
    points: int = POINTS,
    normalize: str = NORMALIZE,
    seed: int = SEED,
    workers: int = WORKERS,
    backend: str = BACKEND,
    device: str = DEVICE,
    progress: bool = PROGRESS,
) -> None:
    """Nearest training shape (by CD, LFD or both) of each generated shape: histogram and percentile renders."""
    import numpy as np

    from wavediff.models.evaluation.novelty import Novelty, nearest_of, nearest_training, write_report

    chosen, normalize = _metric_list(metrics, ("cd", "lfd")), _normalize(normalize)
    gen = _load(generated, points, seed, "generated", workers, progress)
    tr = _load(train, points, seed, "train", workers, progress)
    results: dict[str, Novelty] = {}
    for metric in chosen:
        if metric == "cd":
            results["CD"] = nearest_training(gen.points, tr.points, normalize, workers=workers, backend=backend,
                                             device=device, progress=progress)
        else:
            from wavediff.models.evaluation.lfd import pairwise_lfd

            results["LFD"] = nearest_of(pairwise_lfd(_descriptors(gen.paths, workers, progress, "--generated"),
                                                     _descriptors(tr.paths, workers, progress, "--train")))
    settings = {"generated": str(generated), "train": str(train), "points": points, "normalize": normalize,
                "seed": seed, "metrics": list(results), "cd": CD_CONVENTION, "lfd": LFD_CONVENTION,
                "units": "raw (CD squared); PNGs show CD x 10^3 and LFD raw"}
    write_report(out, gen, tr, results, settings)
    typer.echo(f"{len(gen)} generated vs {len(tr)} training shapes")
    for metric, result in results.items():
        d = result.distance * SCALE[metric]
        typer.echo(f"nearest-training {metric} ({UNIT[metric]}): mean {d.mean():.4f}  median {np.median(d):.4f}  "
                   + "  ".join(f"p{p} {np.percentile(d, p):.4f}" for p in result.picks))
        for p, g in result.picks.items():
            typer.echo(f"  p{p}: {gen.names[g]} -> {tr.names[int(result.nearest[g])]} ({metric} {d[g]:.4f})")
    typer.echo(f"wrote {out / 'novelty.json'} and its PNGs in {out}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
