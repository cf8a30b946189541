"""Train a reconstruction encoder (points or image → the coarse volume C) on a set from :mod:`.recon_data`.

MSE on the scaled C (the generator's units). Every batch is a pure function of (seed, step), so
``--resume`` from ``OUT/latest`` replays exactly what an uninterrupted run would have seen. Augmentation,
drawn per batch: for points, a random point count in [points_min, points_max] out of the stored ones and
Gaussian jitter of σ ∈ [0, noise_max] (×1.8 of the shape's longest side), then the inference normalisation;
for images, one of the stored random views. The weights with the lower held-out loss (raw or EMA) are
exported as ``recon_<kind>.safetensors`` + ``recon_<kind>.json`` into a model folder.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from wavediff.models.config import Preset
from wavediff.models.nn.checkpoint import load_state, save_state
from wavediff.models.nn.recon import ReconConfig, build_encoder, save_recon
from wavediff.models.precision import resolve_precision


@dataclass
class ReconTrainConfig:
    kind: str
    data: str
    model: str  # the model folder whose C the encoder predicts (its preset's coarse size and scale)
    out: str
    val_data: str | None = None
    steps: int = 2000
    batch_size: int = 16
    lr: float = 1e-3
    width: int = 8
    ema_decay: float = 0.995
    ckpt_every: int = 200
    points_min: int = 512
    points_max: int = 4096
    noise_max: float = 0.01
    seed: int = 0
    threads: int = 0
    precision: str = "auto"


class ReconSet:
    """The arrays of one set, memory-mapped; targets scaled into the generator's units."""

    def __init__(self, root: str | Path, coarse_scale: float):
        r = Path(root)
        self.meta = json.loads((r / "meta.json").read_text())
        self.points = np.load(r / "points.npy", mmap_mode="r")
        self.images = np.load(r / "images.npy", mmap_mode="r")
        self.coarse = np.load(r / "coarse.npy", mmap_mode="r")
        self.scale = coarse_scale

    def __len__(self) -> int:
        return len(self.coarse)

    def target(self, idx: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.stack([self.coarse[i] for i in idx]) * self.scale).float()[:, None]

    def points_batch(self, idx: np.ndarray, rng: np.random.Generator, n: int, noise: np.ndarray) -> torch.Tensor:
        from wavediff.models.representation.inputs import normalize_cloud

        out = []
        for k, i in enumerate(idx):
            pts = np.asarray(self.points[i], dtype=np.float32)
            pts = pts[rng.choice(len(pts), size=n, replace=n > len(pts))]
            pts = pts + rng.normal(0.0, 1.8 * noise[k], pts.shape).astype(np.float32)
            out.append(normalize_cloud(pts))
        return torch.from_numpy(np.stack(out))

    def images_batch(self, idx: np.ndarray, views: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.stack([np.asarray(self.images[i, v], dtype=np.float32)
                                          for i, v in zip(idx, views, strict=True)]))


def batch(cfg: ReconTrainConfig, data: ReconSet, rng: np.random.Generator, idx: np.ndarray) -> torch.Tensor:
    if cfg.kind == "points":
        n = int(rng.integers(cfg.points_min, cfg.points_max + 1))
        return data.points_batch(idx, rng, n, rng.uniform(0.0, cfg.noise_max, len(idx)))
    return data.images_batch(idx, rng.integers(0, data.images.shape[1], len(idx)))


def val_batches(cfg: ReconTrainConfig, data: ReconSet, size: int = 16) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Fixed held-out batches: 2048 points with σ = noise_max / 2, or the first stored view."""
    rng = np.random.default_rng(12345)
    out = []
    for start in range(0, len(data), size):
        idx = np.arange(start, min(start + size, len(data)))
        if cfg.kind == "points":
            x = data.points_batch(idx, rng, 2048, np.full(len(idx), cfg.noise_max / 2))
        else:
            x = data.images_batch(idx, np.zeros(len(idx), dtype=np.int64))
        out.append((x, data.target(idx)))
    return out


class ReconTrainer:
    def __init__(self, cfg: ReconTrainConfig, resume: bool = False):
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.cfg = cfg
        self.preset = Preset.load(Path(cfg.model) / "config.json")
        self.net_cfg = ReconConfig(kind=cfg.kind, coarse_size=self.preset.coarse_size, width=cfg.width)
        torch.manual_seed(cfg.seed)
        self.net = build_encoder(self.net_cfg)
        self.ema = build_encoder(self.net_cfg)
        self.ema.load_state_dict(self.net.state_dict())
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr, weight_decay=1e-4)
        self.data = ReconSet(cfg.data, self.preset.coarse_scale)
        self.val = val_batches(cfg, ReconSet(cfg.val_data, self.preset.coarse_scale)) if cfg.val_data else []
        self.precision = resolve_precision(cfg.precision, "cpu")
        self.out = Path(cfg.out)
        self.step = 0
        if resume:
            self._load(self.out / "latest")

    def _lr(self) -> float:
        warm = min(1.0, (self.step + 1) / 100)
        return float(self.cfg.lr * warm * 0.5 * (1 + np.cos(np.pi * min(1.0, self.step / self.cfg.steps))))

    def _autocast(self) -> torch.autocast:
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.precision == "bf16")

    def train_step(self) -> float:
        rng = np.random.default_rng([self.cfg.seed, self.step])
        idx = np.sort(rng.choice(len(self.data), size=self.cfg.batch_size, replace=False))
        x, y = batch(self.cfg, self.data, rng, idx), self.data.target(idx)
        for group in self.opt.param_groups:
            group["lr"] = self._lr()
        with self._autocast():
            pred = self.net(x).float()
        loss = torch.mean((pred - y) ** 2)
        self.opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
        self.opt.step()
        with torch.no_grad():
            for e, p in zip(self.ema.parameters(), self.net.parameters(), strict=True):
                e.mul_(self.cfg.ema_decay).add_(p.detach(), alpha=1 - self.cfg.ema_decay)
        self.step += 1
        return float(loss.detach())

    @torch.no_grad()
    def validate(self, net: nn.Module) -> float:
        net.eval()
        losses = [float(torch.mean((net(x).float() - y) ** 2)) * len(y) for x, y in self.val]
        net.train()
        return sum(losses) / max(1, sum(len(y) for _, y in self.val))

    def _save(self, folder: Path) -> None:
        tmp = folder.with_name(folder.name + ".tmp")
        tmp.mkdir(parents=True, exist_ok=True)
        save_state(self.net, tmp / "net.safetensors")
        save_state(self.ema, tmp / "ema.safetensors")
        torch.save({"opt": self.opt.state_dict(), "step": self.step}, tmp / "state.pt")
        (tmp / "config.json").write_text(json.dumps({"train": asdict(self.cfg), "net": self.net_cfg.to_dict()}))
        if folder.exists():
            import shutil

            shutil.rmtree(folder)
        tmp.rename(folder)

    def _load(self, folder: Path) -> None:
        load_state(self.net, folder / "net.safetensors")
        load_state(self.ema, folder / "ema.safetensors")
        state = torch.load(folder / "state.pt", weights_only=True)
        self.opt.load_state_dict(state["opt"])
        self.step = int(state["step"])

    def train(self, until: int | None = None) -> dict[str, object]:
        """Train to ``cfg.steps`` (or stop at ``until``, checkpointed, as an interruption would)."""
        stop = min(self.cfg.steps, until) if until is not None else self.cfg.steps
        self.out.mkdir(parents=True, exist_ok=True)
        log_path = self.out / "log.csv"
        new_log = not log_path.exists() or self.step == 0
        with open(log_path, "w" if new_log else "a", newline="") as fh:
            log = csv.writer(fh)
            if new_log:
                log.writerow(["step", "train_loss", "val_raw", "val_ema", "seconds_per_step"])
            t0, recent = time.perf_counter(), []
            while self.step < stop:
                recent.append(self.train_step())
                if self.step % self.cfg.ckpt_every == 0 or self.step == stop:
                    dt = (time.perf_counter() - t0) / len(recent)
                    row = [self.step, float(np.mean(recent)), self.validate(self.net), self.validate(self.ema), dt]
                    log.writerow(row)
                    fh.flush()
                    print(json.dumps(dict(zip(["step", "train", "val_raw", "val_ema", "s_per_step"], row,
                                              strict=True))), flush=True)
                    self._save(self.out / "latest")
                    t0, recent = time.perf_counter(), []
        return {"step": self.step, "out": str(self.out)}


def export_encoder(run: str | Path, model: str | Path, weights: str = "auto", half: bool = True) -> dict[str, object]:
    """Copy a run's raw or EMA weights (``auto``: the lower last held-out loss) into ``model`` as
    ``recon_<kind>.safetensors`` (float16 unless ``half`` is off) with its config and measured loss in
    ``recon_<kind>.json``."""
    run, model = Path(run), Path(model)
    cfg = json.loads((run / "latest" / "config.json").read_text())
    with open(run / "log.csv") as fh:
        last = list(csv.DictReader(fh))[-1]
    if weights == "auto":
        weights = "ema" if float(last["val_ema"] or "inf") <= float(last["val_raw"] or "inf") else "raw"
    net = build_encoder(ReconConfig(**cfg["net"]))
    load_state(net, run / "latest" / ("ema.safetensors" if weights == "ema" else "net.safetensors"))
    meta = {"weights": weights, "steps": int(last["step"]), "val_loss": float(last[f"val_{weights}"] or "nan"),
            "train": cfg["train"]}
    save_recon(model, net, meta, half=half)
    return {**meta, "net": cfg["net"]}
