"""Export: a servable model folder from a generator run and a detail run (or an exported model's detail
predictor), taking per run the EMA or raw weights by the lower final validation loss."""

from __future__ import annotations

import csv
import json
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
    ``detail_run`` may also be an exported model folder: its detail predictor is taken as it is
    (to ship a retrained generator with an unchanged detail predictor). ``category`` and ``version`` label
    the model in its config (what ``/v1/models`` shows); unset, the preset's category and no version.
    """
    choice: dict[str, str] = {}
    nets: dict[str, nn.Module] = {}
    preset = Preset.load(Path(generator_run) / "config.json")
    data = json.loads((Path(generator_run) / "train.json").read_text())["data"]
    lo, hi = coarse_range(CoefficientDataset(data), preset.coarse_scale)
    preset = preset.with_(extra={**preset.extra, "coarse_range": [lo, hi]}, category=category or preset.category,
                          version=version or preset.version)
    built = build_networks(preset)
    runs = [Path(generator_run), Path(detail_run)]
    if not (runs[1] / "log.csv").exists() and (runs[1] / "detail.safetensors").is_file():
        other = Preset.load(runs[1] / "config.json")
        if other.detail != preset.detail:
            raise ValueError(f"{detail_run}: detail predictor architecture differs from {generator_run}'s preset")
        load_state(built["detail"], runs[1] / "detail.safetensors")
        nets["detail"], choice["detail"] = built["detail"], f"from {detail_run}"
        runs = runs[:1]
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
    (Path(out) / "weights.json").write_text(json.dumps(choice, indent=1))
    return choice
