"""3-D U-Net (generator and detail predictor) and the latent encoder.

One U-Net implementation serves both roles (improved-diffusion layout, 3-D only):
- generator: timestep embedding (sinusoidal → 2-layer MLP) with scale-shift GroupNorm, and an
  optional latent z that scales the normalised features (AdaGN in the DiffAE style:
  h ← (1 + s_z)·(GN(h)·(1 + s_t) + b_t)); s_z's projection is zero-initialised, so z = None is the
  unconditional model and dropping z in training teaches both.
- detail predictor: no timestep; GroupNorm (not the authors' LayerNorm over 76³), so it runs at any
  preset's size.
Skips handle odd sizes (46 → 23 → 12 → 6 and back) by upsampling to the skip's exact size.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from wavediff.models.config import EncoderConfig, UNetConfig
from wavediff.models.nn.layers import Conv3d


def _zero(module: nn.Module) -> nn.Module:
    for p in module.parameters():
        nn.init.zeros_(p)
    return module


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    return F.pad(emb, (0, dim % 2))


class ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, groups: int, emb_dim: int, latent_dim: int, dropout: float):
        super().__init__()
        self.norm1 = nn.GroupNorm(min(groups, cin), cin)
        self.conv1 = Conv3d(cin, cout, 3, padding=1)
        self.norm2 = nn.GroupNorm(min(groups, cout), cout)
        self.emb = nn.Linear(emb_dim, 2 * cout) if emb_dim else None
        self.latent = _zero(nn.Linear(latent_dim, cout)) if latent_dim else None
        self.drop = nn.Dropout(dropout)
        self.conv2 = _zero(Conv3d(cout, cout, 3, padding=1))
        self.skip = Conv3d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor | None, z: torch.Tensor | None,
                z_mask: torch.Tensor | None = None, s_z: torch.Tensor | None = None) -> torch.Tensor:
        """``s_z`` (B, cout) replaces this block's projection of z (refinement of the projections)."""
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.norm2(h)
        if self.emb is not None and emb is not None:
            scale, shift = self.emb(F.silu(emb))[:, :, None, None, None].chunk(2, dim=1)
            h = h * (1 + scale) + shift
        if self.latent is not None and (z is not None or s_z is not None):
            if s_z is None:
                s_z = self.latent(z)
            if z_mask is not None:  # per-sample latent dropout (0 = unconditional)
                s_z = s_z * z_mask[:, None]
            h = h * (1 + s_z[:, :, None, None, None])
        h = self.conv2(self.drop(F.silu(h)))
        return self.skip(x) + h


class AttentionBlock(nn.Module):
    """Global self-attention over voxels; only used at the (small) bottleneck."""

    def __init__(self, ch: int, groups: int, heads: int):
        super().__init__()
        self.norm = nn.GroupNorm(min(groups, ch), ch)
        self.qkv = nn.Conv1d(ch, 3 * ch, 1)
        self.proj = _zero(nn.Conv1d(ch, ch, 1))
        self.heads = heads

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, *sp = x.shape
        h = self.qkv(self.norm(x).reshape(b, c, -1))
        q, k, v = h.reshape(b, 3, self.heads, c // self.heads, -1).transpose(-1, -2).unbind(1)
        a = F.scaled_dot_product_attention(q, k, v)  # (b, heads, n, c/heads)
        out = self.proj(a.transpose(-1, -2).reshape(b, c, -1))
        return x + out.reshape(b, c, *sp)


class UNet3D(nn.Module):
    def __init__(self, cfg: UNetConfig, in_channels: int = 1, out_channels: int = 1):
        super().__init__()
        self.cfg = cfg
        ch = cfg.base_channels
        emb_dim = 4 * ch if cfg.time_embed else 0
        self.time_mlp = (nn.Sequential(nn.Linear(ch, emb_dim), nn.SiLU(), nn.Linear(emb_dim, emb_dim))
                         if cfg.time_embed else None)
        block = lambda i, o: ResBlock(i, o, cfg.groups, emb_dim, cfg.latent_dim, cfg.dropout)  # noqa: E731
        self.inp = Conv3d(in_channels, ch, 3, padding=1)
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        skips = [ch]
        cur = ch
        for level, mult in enumerate(cfg.channel_mult):
            blocks = nn.ModuleList()
            for _ in range(cfg.num_res_blocks):
                blocks.append(block(cur, ch * mult))
                cur = ch * mult
                skips.append(cur)
            self.down.append(blocks)
            last = level == len(cfg.channel_mult) - 1
            self.downsample.append(nn.Identity() if last else Conv3d(cur, cur, 3, stride=2, padding=1))
            if not last:
                skips.append(cur)
        self.mid1 = block(cur, cur)
        self.mid_attn = AttentionBlock(cur, cfg.groups, cfg.num_heads) if cfg.attention else nn.Identity()
        self.mid2 = block(cur, cur)
        self.up = nn.ModuleList()
        self.upconv = nn.ModuleList()
        for level, mult in reversed(list(enumerate(cfg.channel_mult))):
            blocks = nn.ModuleList()
            for _ in range(cfg.num_res_blocks + 1):
                blocks.append(block(cur + skips.pop(), ch * mult))
                cur = ch * mult
            self.up.append(blocks)
            self.upconv.append(Conv3d(cur, cur, 3, padding=1) if level > 0 else nn.Identity())
        self.out = nn.Sequential(nn.GroupNorm(min(cfg.groups, cur), cur), nn.SiLU(),
                                 _zero(Conv3d(cur, out_channels, 3, padding=1)))

    def res_blocks(self) -> list[ResBlock]:
        """The residual blocks in the order ``forward`` calls them."""
        return ([b for blocks in self.down for b in blocks] + [self.mid1, self.mid2]
                + [b for blocks in self.up for b in blocks])

    def latent_projections(self, z: torch.Tensor) -> list[torch.Tensor]:
        """Each block's AdaGN scale from z: the alternative variables of shape-guided refinement."""
        return [b.latent(z) for b in self.res_blocks()]

    def forward(self, x: torch.Tensor, t: torch.Tensor | None = None, z: torch.Tensor | None = None,
                z_mask: torch.Tensor | None = None, z_proj: list[torch.Tensor] | None = None) -> torch.Tensor:
        """``z_proj`` (from ``latent_projections``, possibly refined) replaces z in every block."""
        proj = iter(z_proj) if z_proj is not None else None

        def block(b: ResBlock, h: torch.Tensor) -> torch.Tensor:
            return b(h, emb, z, z_mask, next(proj) if proj is not None else None)

        emb = None
        if self.time_mlp is not None:
            if t is None:
                raise ValueError("this U-Net needs a timestep")
            # in the input's dtype, as the network's weights are (float64 in tests/test_ddp.py)
            emb = self.time_mlp(timestep_embedding(t, self.cfg.base_channels).to(x.dtype))
        h = self.inp(x)
        hs = [h]
        for blocks, down in zip(self.down, self.downsample, strict=True):
            for b in blocks:
                h = block(b, h)
                hs.append(h)
            if not isinstance(down, nn.Identity):
                h = down(h)
                hs.append(h)
        h = block(self.mid2, self.mid_attn(block(self.mid1, h)))
        for blocks, upconv in zip(self.up, self.upconv, strict=True):
            for b in blocks:
                skip = hs.pop()
                h = block(b, torch.cat([h, skip], dim=1))
            if not isinstance(upconv, nn.Identity):
                h = upconv(F.interpolate(h, size=hs[-1].shape[2:], mode="nearest"))
        return self.out(h)


class Encoder(nn.Module):
    """5 conv layers (kernel 4, stride 2) + instance norm + LeakyReLU, then a linear map to z.

    The coarse volume is zero-padded to a power of two (46 → 64, as the authors do; 28 → 64) so the
    last layer still sees 2³ voxels. The default ``flatten`` head leaves that layer un-normalised and
    feeds all 8 voxels to the linear map. The legacy ``mean`` head (instance norm over those 8 voxels,
    then a global average) leaves little of the input in z, and the first bundled model's encoder
    trained with it gave every shape nearly the same code.
    """

    def __init__(self, cfg: EncoderConfig, coarse_size: int):
        super().__init__()
        self.pad_to = max(64, 1 << (coarse_size - 1).bit_length())
        self.head = cfg.head
        layers: list[nn.Module] = []
        cin = 1
        for i, c in enumerate(cfg.channels):
            unnormed = cfg.head == "flatten" and i == len(cfg.channels) - 1  # the flatten head's last layer
            layers.append(Conv3d(cin, c, 4, stride=2, padding=1, bias=unnormed))
            if not unnormed:
                layers.append(nn.InstanceNorm3d(c))
            layers.append(nn.LeakyReLU(0.02))
            cin = c
        self.conv = nn.Sequential(*layers)
        side = self.pad_to >> len(cfg.channels)
        self.fc = nn.Linear(cin * side**3 if cfg.head == "flatten" else cin, cfg.latent_dim)

    def forward(self, coarse: torch.Tensor) -> torch.Tensor:
        pad = self.pad_to - coarse.shape[-1]
        lo = pad // 2
        h = self.conv(F.pad(coarse, (lo, pad - lo) * 3))
        return self.fc(h.flatten(1) if self.head == "flatten" else h.mean(dim=(2, 3, 4)))


def detail_input(coarse: torch.Tensor, size: int) -> torch.Tensor:
    """What the detail predictor sees: the coarse volume upsampled (nearest, as the authors do) to D's size."""
    return F.interpolate(coarse, size=(size,) * 3, mode="nearest")


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
