"""``wavediff import-nwd``: serve the authors' released NWD checkpoints (see models/nn/nwd_import.py)."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def import_nwd_cmd(
    generator: Path = typer.Option(..., "--generator", help="Generator .pth (Wavelet-Generation's, or with "
                                   "--encoder Wavelet-Inversion's conditional one)."),
    detail: Path = typer.Option(..., "--detail", help="Detail predictor .pth."),
    out: Path = typer.Option(..., "--out", help="Model folder to write (config.json, safetensors, README.md)."),
    encoder: Path | None = typer.Option(None, "--encoder", help="Wavelet-Inversion's autoencoder .pth: enables "
                                        "invert and manipulation; --generator is then the conditional one."),
    unconditional: Path | None = typer.Option(None, "--unconditional", help="With --encoder: Wavelet-Generation's "
                                              "generator too, for generate and seed sources."),
    category: str = typer.Option("chair", "--category", help="Shape category the weights were trained on."),
    preset: str = typer.Option("nwd", "--preset", help="Architecture: nwd (the released models) or nwd-tiny "
                               "(the same layers at a test size).", hidden=True),
) -> None:
    """Convert the authors' released checkpoints into a wavediff model folder (weights-only loading:
    a file that would run pickled code, or whose tensors do not match the architecture, is refused)."""
    from wavediff.models.errors import InvalidCheckpoint
    from wavediff.models.nn.nwd_import import import_nwd

    if out.exists() and any(out.iterdir()):
        typer.echo(f"error: {out} exists and is not empty; choose another --out", err=True)
        raise typer.Exit(2)
    try:
        report = import_nwd(generator, detail, out, encoder=encoder, unconditional=unconditional, category=category,
                            preset=preset)
    except InvalidCheckpoint as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if report["ignored"]:
        typer.echo(f"ignored {report['ignored']['count']} tensors: {report['ignored']['why']}", err=True)
    typer.echo(json.dumps(report, indent=1))
