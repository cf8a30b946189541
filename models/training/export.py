"""Export: a servable model folder from a generator run and a detail run (or an exported model's detail
predictor), taking per run the EMA or raw weights by the lower final validation loss."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
from torch import nn

from wavediff.models.config import Preset
from wavediff.models.data.dataset import CoefficientDataset
from wavediff.models.nn.checkpoint import build_networks, load_state, save_checkpoint


def coarse_range(ds: CoefficientDataset, scale: float) -> tuple[float, float]:
    """Min and max of the scaled coarse volumes over a dataset (chunk by chunk, memory-mapped)."""
    lo, hi = np.inf, -np.inf
    for coarse, _ in ds.chunks:
        lo, hi = min(lo, float(coarse.min())), max(hi, float(coarse.max()))
    return lo * scale, hi * scale


def export_model(generator_run: Path | str, detail_run: Path | str, out: Path | str, weights: str = "auto",
                 half: bool = True, category: str | None = None, version: str | None = None) -> dict:
    """Assemble a servable checkpoint folder from a generator run and a detail run.

    ``weights='auto'`` takes, per run, EMA or raw weights by the lower final validation loss.
    Either run may also be an exported model folder, whose networks are taken as they are: a retrained
    generator ships with an unchanged detail predictor, or a retrained detail predictor beside an unchanged
    generator, encoder, prior, clamp range and reconstruction encoders. ``category`` and ``version`` label
    the model in its config (what ``/v1/models`` shows); unset, the preset's category and no version.
    """
    choice: dict[str, str] = {}
    nets: dict[str, nn.Module] = {}
    gen_folder = _is_model_folder(Path(generator_run), "generator")
    preset = Preset.load(Path(generator_run) / "config.json")
    if not gen_folder:  # a run: the clamp range of x̂₀ is its training set's
        data = json.loads((Path(generator_run) / "train.json").read_text())["data"]
        lo, hi = coarse_range(CoefficientDataset(data), preset.coarse_scale)
        preset = preset.with_(extra={**preset.extra, "coarse_range": [lo, hi]})
    preset = preset.with_(category=category or preset.category, version=version or preset.version)
    built = build_networks(preset)
    runs = [Path(generator_run), Path(detail_run)]
    folders = {"generator": gen_folder, "detail": _is_model_folder(runs[1], "detail")}
    for run, role in zip(list(runs), folders, strict=True):
        if not folders[role]:
            continue
        other = Preset.load(run / "config.json")
        names = ["detail"] if role == "detail" else [n for n in ("generator", "encoder", "prior")
                                                     if (run / f"{n}.safetensors").is_file()]
        for name in names:
            if name != "prior" and getattr(other, name) != getattr(preset, name):
                raise ValueError(f"{run}: {name} architecture differs from {generator_run}'s preset")
            load_state(built[name], run / f"{name}.safetensors")
            nets[name], choice[name] = built[name], f"from {run}"
        runs.remove(run)
    for run in runs:
        with open(run / "log.csv") as f:
            rows = list(csv.DictReader(f))
        use_ema = weights == "ema" or (weights == "auto" and rows and
                                       float(rows[-1]["val_loss_ema"]) <= float(rows[-1]["val_loss"]))
        for f in sorted((run / "latest").glob("*.safetensors")):
            name = f.stem.removesuffix("_ema")
            if f.stem.endswith("_ema") != use_ema and name != "prior":
                continue
            load_state(built[name], f)
            nets[name] = built[name]
            choice[name] = "fixed" if name == "prior" else ("ema" if use_ema else "raw")
    save_checkpoint(out, preset, nets, half=half)
    if gen_folder and Path(generator_run).resolve() != Path(out).resolve():
        # reconstruction encoders predict the generator's coarse volumes, so they stay valid beside it
        for f in Path(generator_run).glob("recon_*"):
            shutil.copy2(f, Path(out) / f.name)
    (Path(out) / "weights.json").write_text(json.dumps(choice, indent=1))
    return choice


def _is_model_folder(path: Path, role: str) -> bool:
    """An exported model folder (weights, no training log) rather than a training run."""
    return not (path / "log.csv").exists() and (path / f"{role}.safetensors").is_file()
