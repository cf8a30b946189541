"""Encoders for reconstruction (paper §5.4): a point cloud or one image → the shape's coarse volume C.

The paper maps each input kind onto the latent z that the shape encoder gives for the same shape, then
samples from seed noise. The bundled models' z steers sampling from seed noise only weakly (the chair
card), so these encoders regress what determines the shape here: the coarse volume C itself (scaled, the
generator's units). z = Enc(Ĉ) and the shape's x_T (DDIM inversion of Ĉ) follow from it exactly as an
uploaded mesh's do, and ``noise='seed'`` keeps the paper's route one option away.

- :class:`PointGridEncoder`: points are splatted into a 32³ density grid over [-1, 1]³ (trilinear
  weights, normalised by the point count, so any N and any order give the same input), then a small 3-D
  U-Net maps density to C. A convolution sees where the surface is locally, which a PointNet's single
  global feature does not; inside/outside comes from the receptive field (8³ bottleneck).
- :class:`ImageEncoder`: a 2-D CNN to a global feature, then a 3-D decoder from 7³ to C's 28³.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from wavediff.models.nn.layers import Conv3d

KINDS = ("points", "image")
GRID = 32  # density grid of the point encoder


@dataclass(frozen=True)
class ReconConfig:
    kind: str  # "points" | "image"
    coarse_size: int  # C's side (the model's preset)
    width: int = 8  # channels at the finest level

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def _norm(ch: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, ch), ch)


class _Res(nn.Module):
    def __init__(self, ch: int, dims: int = 3):
        super().__init__()
        conv = Conv3d if dims == 3 else nn.Conv2d
        self.body = nn.Sequential(_norm(ch), nn.SiLU(), conv(ch, ch, 3, padding=1), _norm(ch), nn.SiLU(),
                                  conv(ch, ch, 3, padding=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


def points_to_grid(points: torch.Tensor, grid: int = GRID) -> torch.Tensor:
    """(B, N, 3) points in [-1, 1]³ → (B, 1, g, g, g) trilinear density, total mass g³/8 whatever N.

    Axis order matches the TSDF ('ij': x, y, z → volume axes 0, 1, 2); points outside are clamped."""
    b, n, _ = points.shape
    u = ((points.clamp(-1, 1) + 1) * 0.5 * (grid - 1)).float()
    lo = u.floor().clamp(0, grid - 2)
    frac = u - lo
    lo = lo.long()
    out = torch.zeros(b, grid ** 3, device=points.device)
    for corner in range(8):
        offs = torch.tensor([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1], device=points.device)
        w = torch.where(offs.bool(), frac, 1 - frac).prod(-1)  # (B, N)
        idx = lo + offs
        flat = (idx[..., 0] * grid + idx[..., 1]) * grid + idx[..., 2]
        out.scatter_add_(1, flat, w)
    return (out * (grid ** 3 / (8.0 * n))).view(b, 1, grid, grid, grid)


class PointGridEncoder(nn.Module):
    """(B, N, 3) normalised points → (B, 1, C, C, C) scaled coarse volume."""

    def __init__(self, cfg: ReconConfig):
        super().__init__()
        self.cfg = cfg
        w = cfg.width  # channels per level: w at 32³, 4w at 16³, 8w at 8³ (the finest level is the costly one)
        self.coarse_size = cfg.coarse_size
        self.inp = nn.Sequential(Conv3d(1, w, 3, padding=1), _Res(w))
        self.down1 = nn.Sequential(Conv3d(w, 4 * w, 3, stride=2, padding=1), _Res(4 * w))
        self.down2 = nn.Sequential(Conv3d(4 * w, 8 * w, 3, stride=2, padding=1), _Res(8 * w), _Res(8 * w),
                                   _Res(8 * w))
        self.up1 = nn.Sequential(Conv3d(12 * w, 4 * w, 3, padding=1), _Res(4 * w))
        self.up0 = nn.Sequential(Conv3d(5 * w, w, 3, padding=1), _Res(w))
        self.out = nn.Sequential(Conv3d(w, w, 3, padding=1), nn.SiLU(), Conv3d(w, 1, 3, padding=1))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        h0 = self.inp(points_to_grid(points))
        h1 = self.down1(h0)
        h2 = self.down2(h1)
        u1 = self.up1(torch.cat([F.interpolate(h2, size=h1.shape[2:], mode="trilinear"), h1], 1))
        u0 = self.up0(torch.cat([F.interpolate(u1, size=h0.shape[2:], mode="trilinear"), h0], 1))
        c = self.coarse_size
        return self.out(F.interpolate(u0, size=(c, c, c), mode="trilinear", align_corners=True))


class ImageEncoder(nn.Module):
    """(B, 2, 64, 64) image (foreground mask, shading) → (B, 1, C, C, C) scaled coarse volume."""

    def __init__(self, cfg: ReconConfig):
        super().__init__()
        self.cfg = cfg
        w = cfg.width
        self.coarse_size = cfg.coarse_size
        layers: list[nn.Module] = [nn.Conv2d(2, 2 * w, 3, padding=1)]
        ch = 2 * w
        for _ in range(4):  # 64 → 4
            layers += [_Res(ch, dims=2), nn.Conv2d(ch, 2 * ch, 3, stride=2, padding=1)]
            ch *= 2
        self.features = nn.Sequential(*layers, _norm(ch), nn.SiLU(), nn.AdaptiveAvgPool2d(2), nn.Flatten())
        self.seed_ch = 4 * w
        self.fc = nn.Sequential(nn.Linear(ch * 4, 512), nn.SiLU(), nn.Linear(512, self.seed_ch * 7 ** 3))
        self.dec = nn.Sequential(_Res(self.seed_ch), nn.Upsample(scale_factor=2, mode="trilinear"),
                                 Conv3d(self.seed_ch, 2 * w, 3, padding=1), _Res(2 * w),
                                 nn.Upsample(scale_factor=2, mode="trilinear"), Conv3d(2 * w, w, 3, padding=1),
                                 _Res(w))
        self.out = nn.Sequential(Conv3d(w, w, 3, padding=1), nn.SiLU(), Conv3d(w, 1, 3, padding=1))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        h = self.fc(self.features(image)).view(-1, self.seed_ch, 7, 7, 7)
        c = self.coarse_size
        return self.out(F.interpolate(self.dec(h), size=(c, c, c), mode="trilinear", align_corners=True))


def build_encoder(cfg: ReconConfig) -> nn.Module:
    if cfg.kind == "points":
        return PointGridEncoder(cfg)
    if cfg.kind == "image":
        return ImageEncoder(cfg)
    raise ValueError(f"unknown reconstruction input kind {cfg.kind!r}; choose from {KINDS}")


def encoder_files(folder: Path, kind: str) -> tuple[Path, Path]:
    """(weights, config) of a model folder's ``kind`` encoder: ``recon_<kind>.safetensors`` / ``.json``."""
    return folder / f"recon_{kind}.safetensors", folder / f"recon_{kind}.json"


def save_recon(folder: str | Path, net: nn.Module, meta: dict[str, object] | None = None,
               half: bool = False) -> None:
    """Write an encoder (its ``cfg`` in the JSON's ``net``, beside any training ``meta``) into a model folder;
    ``half`` stores float16 (loaded back as float32), as the bundled models' other networks are."""
    from wavediff.models.nn.checkpoint import save_state

    cfg = net.cfg  # type: ignore[attr-defined]
    weights, config = encoder_files(Path(folder), cfg.kind)
    save_state(net, weights, half=half)
    config.write_text(json.dumps({**(meta or {}), "net": cfg.to_dict()}, indent=1))


def load_recon(folder: str | Path, device: str = "cpu") -> dict[str, nn.Module]:
    """Every reconstruction encoder a model folder holds, by input kind (none: an empty dict)."""
    from wavediff.models.nn.checkpoint import load_state

    out: dict[str, nn.Module] = {}
    for kind in KINDS:
        weights, config = encoder_files(Path(folder), kind)
        if weights.is_file() and config.is_file():
            net = build_encoder(ReconConfig(**json.loads(config.read_text())["net"]))
            load_state(net, weights)
            out[kind] = net.to(device).eval()
    return out
