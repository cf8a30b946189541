"""``wavediff tsdf | roundtrip | synth | prepare``: the representation and the training data.

Every command imports its heavy modules inside the function body, so building the CLI is cheap.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

UP = typer.Option("+y", "--up", help="The file's up axis: +y (glTF), -y, +x, -x, +z (CAD, 3-D printing, Blender) "
                  "or -z; turned to +y before normalising, as the service's up field does.")


def _up(value: str) -> str:
    """``--up`` checked here, so a typo is a usage error before any file is read."""
    from wavediff.models.representation.frame import UP_ROTATIONS

    if value not in UP_ROTATIONS:
        raise typer.BadParameter(f"{value!r} is not one of {', '.join(UP_ROTATIONS)}", param_hint="--up")
    return value


def register(app: typer.Typer) -> None:
    app.command("tsdf")(tsdf_cmd)
    app.command("roundtrip")(roundtrip_cmd)
    app.command("synth")(synth_cmd)
    app.command("prepare")(prepare_cmd)


def tsdf_cmd(
    mesh: Path = typer.Argument(..., exists=True, dir_okay=False, help="Any mesh trimesh reads."),
    resolution: int = typer.Option(256, "--resolution", "-r", min=8, max=512),
    out: Path = typer.Option(..., "--out", "-o", help="Output .npy (float32, N³, negative inside)."),
    clip: float = typer.Option(0.1, help="Truncation distance in the normalised frame."),
    up: str = UP,
) -> None:
    """Normalise MESH and write its truncated signed distance field."""
    import numpy as np

    from wavediff.models.representation.frame import load_in_model_frame
    from wavediff.models.representation.tsdf import compute_tsdf

    normalised, _ = load_in_model_frame(mesh, up=_up(up))
    volume = compute_tsdf(normalised, resolution, clip)
    np.save(out, volume)
    typer.echo(f"wrote {out} {volume.shape} inside={float((volume < 0).mean()):.4f}")


def roundtrip_cmd(
    mesh: Path = typer.Argument(..., exists=True, dir_okay=False),
    resolution: int = typer.Option(256, "--resolution", "-r", min=16, max=512),
    levels: int = typer.Option(3, "--levels", "-J", min=1, max=6),
    detail_levels: int = typer.Option(1, "--detail-levels", "-K", min=0, help="Coarsest details kept."),
    out: Path | None = typer.Option(None, "--out", "-o", help="Write the reconstructed mesh (.glb/.obj/...)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    up: str = UP,
) -> None:
    """Mesh → TSDF → wavelet pyramid → keep coarse + K details → mesh (the compactness experiment)."""
    from wavediff.models.evaluation.roundtrip import roundtrip

    report, rec_mesh = roundtrip(mesh, resolution, levels, detail_levels, up=_up(up))
    if out is not None and rec_mesh is not None:
        from wavediff.models.representation.mesh_io import export_mesh

        out.write_bytes(export_mesh(rec_mesh, out.suffix.lstrip(".") or "glb"))
        report["out"] = str(out)
    if as_json:
        typer.echo(json.dumps(report))
    else:
        for k, v in report.items():
            typer.echo(f"{k:>16}: {v}")


def synth_cmd(
    family: str = typer.Argument(..., help="A procedural family: chair, armchair, table, airplane, cabinet or lamp."),
    out_dir: Path = typer.Argument(...),
    n: int = typer.Option(16, "-n", min=1),
    seed: int = typer.Option(0, "--seed"),
    resolution: int = typer.Option(128, "--resolution", "-r", min=16, max=512, help="Meshing grid."),
    tsdf: bool = typer.Option(False, "--tsdf", help="Also write <id>.npy TSDFs at --resolution."),
    mesh: bool = typer.Option(True, "--mesh/--no-mesh", help="Write <id>.glb meshes."),
) -> None:
    """Write N procedural shapes (seeds S..S+N-1) as GLB meshes and/or TSDFs, plus part layouts."""
    from wavediff.models.data.shapes import FAMILIES
    from wavediff.models.data.synth import write_family

    if family not in FAMILIES:
        raise typer.BadParameter(f"unknown family {family!r}; choose one of {', '.join(FAMILIES)}", param_hint="FAMILY")
    written = write_family(family, out_dir, n=n, seed=seed, resolution=resolution, mesh=mesh, tsdf=tsdf)
    typer.echo(f"wrote {written} {family} shapes to {out_dir}")


def prepare_cmd(
    paths: list[str] = typer.Argument(..., metavar="SRC OUT",
                                      help="SRC: a folder of meshes (a ShapeNetCore folder is read as one shape per "
                                           "model), or synth:FAMILY:N[:SEED] for a procedural set; OUT: the dataset "
                                           "folder (resumable). With --merge: prepared parts, then OUT."),
    resolution: int = typer.Option(256, "--resolution", "-r", min=16, max=512),
    levels: int = typer.Option(3, "--levels", "-J", min=1, max=6),
    workers: int = typer.Option(1, "--workers", "-w", min=1),
    chunk_size: int = typer.Option(64, "--chunk-size", min=1),
    shard: str | None = typer.Option(None, "--shard", metavar="K/N",
                                     help="Prepare the K-th of N disjoint parts (by a hash of each shape's id), one "
                                          "per machine or process; join them with --merge."),
    split: Path | None = typer.Option(None, "--split", exists=True, dir_okay=False,
                                      help="Keep only the model ids this file lists (one per line, or ShapeNet's "
                                           "CSV with --split-name)."),
    split_name: str | None = typer.Option(None, "--split-name",
                                          help="The split of a ShapeNet CSV: train, val or test."),
    merge_parts: bool = typer.Option(False, "--merge", help="Join prepared parts (the shards of one set) into OUT."),
) -> None:
    """Build a chunked coarse/detail coefficient dataset for training. Inputs that fail are listed in
    OUT/failures.tsv (id, path, reason) and the run goes on."""
    from wavediff.models.data.prepare import merge, parse_shard, prepare, read_split

    if merge_parts:
        if len(paths) < 2:
            raise typer.BadParameter("--merge takes the prepared parts, then OUT", param_hint="PATHS")
        summary = merge([Path(p) for p in paths[:-1]], Path(paths[-1]))
    else:
        if len(paths) != 2:
            raise typer.BadParameter(f"takes SRC and OUT, got {len(paths)} paths (--merge joins parts)",
                                     param_hint="PATHS")
        try:
            part = parse_shard(shard) if shard else None
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--shard") from exc
        ids = read_split(split, split_name) if split else None
        summary = prepare(paths[0], Path(paths[1]), resolution=resolution, levels=levels, workers=workers,
                          chunk_size=chunk_size, shard=part, split=ids)
    typer.echo(json.dumps(summary))
