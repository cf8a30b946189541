"""The authors' released NWD architectures, re-implemented so that their checkpoints load tensor for tensor.

- :class:`NWDUNet`: the generator U-Net of Wavelet-Generation (improved-diffusion's 3-D U-Net: time
  embedding *added* after each block's first conv), or, with ``latent_dim``, Wavelet-Inversion's
  conditional U-Net (time scale-shift times a per-block linear projection of z, and no normalisation
  before that modulation in the second half of each block).
- :class:`NWDDetailUNet`: the detail predictor (no timestep; ``LayerNorm`` over the spatial dims with a
  per-voxel affine, so it is tied to its 76³ input).
- :class:`NWDEncoder`: the encoder half of Wavelet-Inversion's voxel autoencoder (coarse volume padded
  by 9 to 64³, four k4 s2 conv + instance norm + LeakyReLU(0.02) stages, a k4 conv to z).
- :class:`NWDGenerator`: what the pipeline calls "generator" for an imported model: the conditional
  U-Net for rows with a code and the unconditional one for rows without, behind the interface of
  :class:`wavediff.models.nn.networks.UNet3D` (``forward(x, t, z, z_mask, z_proj)``, ``res_blocks``,
  ``latent_projections``).

Module names and nesting follow the released state_dicts (``input_blocks.{i}.{j}.in_layers.0.weight``,
...), which is what makes the import a prefix map; ``tests/data/nwd_state_dicts.json`` records the
authors' names and shapes and the tests check them against these classes. The numerics were checked
against the authors' modules with random weights (``benchmarks/parity_nwd.py``).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from wavediff.models.errors import InvalidRequest
from wavediff.models.nn.layers import Conv3d
from wavediff.models.nn.networks import timestep_embedding


class GroupNorm32(nn.GroupNorm):
    """GroupNorm with 32 groups, computed in float32 whatever the input dtype (as the authors')."""

    def __init__(self, channels: int) -> None:
        super().__init__(32, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.float()).type(x.dtype)


def _conv(cin: int, cout: int, k: int = 3, stride: int = 1) -> Conv3d:
    return Conv3d(cin, cout, k, stride=stride, padding=k // 2)


def _crop_to(h: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Nearest-×2 upsampling overshoots an odd size by one voxel (23 → 24): drop the last one per axis."""
    return h[..., : like.shape[-3], : like.shape[-2], : like.shape[-1]]


class NWDResBlock(nn.Module):
    """Norm-SiLU-conv, then the time embedding (added, or scale-shift × latent scale when conditional),
    then [norm]-SiLU-dropout-conv, plus a 1×1 skip when the width changes."""

    def __init__(self, cin: int, cout: int, emb_dim: int, latent_dim: int = 0, dropout: float = 0.0) -> None:
        super().__init__()
        self.in_layers = nn.Sequential(GroupNorm32(cin), nn.SiLU(), _conv(cin, cout))
        self.conditional = latent_dim > 0
        self.emb_layers = nn.Sequential(nn.SiLU(), nn.Linear(emb_dim, 2 * cout if self.conditional else cout))
        if self.conditional:
            self.out_layers = nn.Sequential(nn.SiLU(), nn.Dropout(dropout), _conv(cout, cout))
            self.linear_sem = nn.Linear(latent_dim, cout)
        else:
            self.out_layers = nn.Sequential(GroupNorm32(cout), nn.SiLU(), nn.Dropout(dropout), _conv(cout, cout))
        self.skip_connection = nn.Identity() if cin == cout else Conv3d(cin, cout, 1)

    @property
    def latent(self) -> nn.Linear | None:
        """The block's projection of z (the pipeline's refinement moves an offset to its output)."""
        return self.linear_sem if self.conditional else None

    def forward(self, x: torch.Tensor, emb: torch.Tensor, z_scale: torch.Tensor | None = None) -> torch.Tensor:
        h = self.in_layers(x)
        e = self.emb_layers(emb).type(h.dtype)[:, :, None, None, None]
        if self.conditional:
            if z_scale is None:
                raise ValueError("the conditional U-Net needs a code for every row")
            scale, shift = e.chunk(2, dim=1)
            h = (self.out_layers[0](h) * (1 + scale) + shift) * z_scale[:, :, None, None, None]
            h = self.out_layers[2](self.out_layers[1](h))
        else:
            h = self.out_layers(h + e)
        return self.skip_connection(x) + h


class NWDAttention(nn.Module):
    """Single-head (by default) self-attention over all voxels, with 1×1 Conv1d projections."""

    def __init__(self, channels: int, num_heads: int = 1, norm: type[nn.Module] = GroupNorm32) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.norm = norm(channels)
        self.qkv = nn.Conv1d(channels, 3 * channels, 1)
        self.proj_out = nn.Conv1d(channels, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, *spatial = x.shape
        flat = x.reshape(b, c, -1)
        qkv = self.qkv(self.norm(flat)).reshape(b * self.num_heads, -1, flat.shape[-1])
        q, k, v = qkv.chunk(3, dim=1)
        scale = q.shape[1] ** -0.25  # split between q and k, as the authors (stable in fp16)
        weight = torch.softmax(torch.einsum("bct,bcs->bts", q * scale, k * scale).float(), dim=-1).type(q.dtype)
        h = torch.einsum("bts,bcs->bct", weight, v).reshape(b, -1, flat.shape[-1])
        return (flat + self.proj_out(h)).reshape(b, c, *spatial)


class _Step(nn.Sequential):
    """One entry of ``input_blocks`` / ``output_blocks``: layers that take (h, emb, z_scale) or just h."""

    def forward(self, h: torch.Tensor, emb: torch.Tensor | None = None,  # type: ignore[override]
                scales: Iterator[torch.Tensor] | None = None) -> torch.Tensor:
        for layer in self:
            if isinstance(layer, NWDResBlock):
                assert emb is not None
                h = layer(h, emb, next(scales) if scales is not None and layer.conditional else None)
            else:
                h = layer(h)
        return h


class _Upsample(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = _conv(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(F.interpolate(x, scale_factor=2, mode="nearest"))


class _Downsample(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.op = _conv(channels, channels, 3, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.op(x)


class NWDUNet(nn.Module):
    """The authors' generator U-Net (46³ → ε̂); conditional on z when ``latent_dim`` > 0."""

    def __init__(self, base_channels: int = 64, channel_mult: Sequence[int] = (1, 2, 2, 2), num_res_blocks: int = 3,
                 num_heads: int = 1, latent_dim: int = 0, dropout: float = 0.0) -> None:
        super().__init__()
        ch = self.base_channels = base_channels
        emb_dim = 4 * ch
        self.latent_dim = latent_dim
        self.time_embed = nn.Sequential(nn.Linear(ch, emb_dim), nn.SiLU(), nn.Linear(emb_dim, emb_dim))
        block = lambda i, o: NWDResBlock(i, o, emb_dim, latent_dim, dropout)  # noqa: E731
        self.input_blocks = nn.ModuleList([_Step(_conv(1, ch))])
        skips, cur = [ch], ch
        for level, mult in enumerate(channel_mult):
            for _ in range(num_res_blocks):
                self.input_blocks.append(_Step(block(cur, mult * ch)))
                cur = mult * ch
                skips.append(cur)
            if level != len(channel_mult) - 1:
                self.input_blocks.append(_Step(_Downsample(cur)))
                skips.append(cur)
        self.middle_block = _Step(block(cur, cur), NWDAttention(cur, num_heads), block(cur, cur))
        self.output_blocks = nn.ModuleList()
        for level, mult in reversed(list(enumerate(channel_mult))):
            for i in range(num_res_blocks + 1):
                layers: list[nn.Module] = [block(cur + skips.pop(), mult * ch)]
                cur = mult * ch
                if level and i == num_res_blocks:
                    layers.append(_Upsample(cur))
                self.output_blocks.append(_Step(*layers))
        self.out = nn.Sequential(GroupNorm32(cur), nn.SiLU(), _conv(ch, 1))

    def res_blocks(self) -> list[NWDResBlock]:
        """The residual blocks in the order ``forward`` calls them (30 in the paper's configuration)."""
        steps = [*self.input_blocks, self.middle_block, *self.output_blocks]
        return [layer for step in steps for layer in step if isinstance(layer, NWDResBlock)]

    def latent_projections(self, z: torch.Tensor) -> list[torch.Tensor]:
        """Each block's scale ``linear_sem(z)``: what the authors' inversion optimises."""
        return [b.linear_sem(z) for b in self.res_blocks()]

    def forward(self, x: torch.Tensor, t: torch.Tensor, z: torch.Tensor | None = None,
                z_proj: Sequence[torch.Tensor] | None = None) -> torch.Tensor:
        emb = self.time_embed(timestep_embedding(t, self.base_channels))
        scales = None
        if self.latent_dim:
            if z_proj is None and z is None:
                raise ValueError("the conditional U-Net needs z or its projections")
            scales = iter(z_proj if z_proj is not None else self.latent_projections(z))  # type: ignore[arg-type]
        h, hs = x.float(), []
        for step in self.input_blocks:
            h = step(h, emb, scales)
            hs.append(h)
        h = self.middle_block(h, emb, scales)
        for step in self.output_blocks:
            skip = hs.pop()
            h = step(torch.cat([_crop_to(h, skip), skip], dim=1), emb, scales)
        return self.out(h.type(x.dtype))


class _SpatialNorm(nn.LayerNorm):
    """LayerNorm over the three spatial dims with a per-voxel affine: the detail predictor's norm."""

    def __init__(self, size: int) -> None:
        super().__init__([size, size, size])


class NWDDetailResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, size: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.in_layers = nn.Sequential(_SpatialNorm(size), nn.SiLU(), _conv(cin, cout))
        self.out_layers = nn.Sequential(_SpatialNorm(size), nn.SiLU(), nn.Dropout(dropout), _conv(cout, cout))
        self.skip_connection = nn.Identity() if cin == cout else Conv3d(cin, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.skip_connection(x) + self.out_layers(self.in_layers(x))


class NWDDetailUNet(nn.Module):
    """The authors' detail predictor: C upsampled (nearest) to 76³ → D, a plain regressor."""

    def __init__(self, size: int = 76, base_channels: int = 64, channel_mult: Sequence[int] = (1, 1, 2, 4),
                 num_res_blocks: int = 3, num_heads: int = 1, dropout: float = 0.0) -> None:
        super().__init__()
        ch = base_channels
        self.input_blocks = nn.ModuleList([nn.Sequential(_conv(1, ch))])
        skips, sizes, cur, sp = [ch], [size], ch, size
        for level, mult in enumerate(channel_mult):
            for _ in range(num_res_blocks):
                self.input_blocks.append(nn.Sequential(NWDDetailResBlock(cur, mult * ch, sp, dropout)))
                cur = mult * ch
                skips.append(cur)
            if level != len(channel_mult) - 1:
                self.input_blocks.append(nn.Sequential(_Downsample(cur)))
                skips.append(cur)
                sizes.append(sp)
                sp = (sp + 1) // 2
        self.middle_block = nn.Sequential(NWDDetailResBlock(cur, cur, sp, dropout), NWDAttention(cur, num_heads),
                                          NWDDetailResBlock(cur, cur, sp, dropout))
        self.output_blocks = nn.ModuleList()
        for level, mult in reversed(list(enumerate(channel_mult))):
            for i in range(num_res_blocks + 1):
                layers: list[nn.Module] = [NWDDetailResBlock(cur + skips.pop(), mult * ch, sp, dropout)]
                cur = mult * ch
                if level and i == num_res_blocks:
                    layers.append(_Upsample(cur))
                    sp = sizes.pop()
                self.output_blocks.append(nn.Sequential(*layers))
        self.out = nn.Sequential(_SpatialNorm(sp), nn.SiLU(), _conv(ch, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, hs = x.float(), []
        for step in self.input_blocks:
            h = step(h)
            hs.append(h)
        h = self.middle_block(h)
        for step in self.output_blocks:
            skip = hs.pop()
            h = step(torch.cat([_crop_to(h, skip), skip], dim=1))
        return self.out(h.type(x.dtype))


class NWDEncoder(nn.Module):
    """z = Enc(C): the coarse volume zero-padded by 9 per side (46³ → 64³), four k4 s2 conv + instance
    norm + LeakyReLU stages, then a k4 conv to a 1³ × ``latent_dim`` code."""

    def __init__(self, base_channels: int = 32, latent_dim: int = 256, coarse_size: int = 46,
                 slope: float = 0.02) -> None:
        super().__init__()
        self.pad = (64 - coarse_size) // 2
        self.slope = slope
        widths = [1, base_channels, 2 * base_channels, 4 * base_channels, 8 * base_channels]
        for k in range(4):
            setattr(self, f"conv_{k + 1}", Conv3d(widths[k], widths[k + 1], 4, stride=2, padding=1, bias=False))
            setattr(self, f"in_{k + 1}", nn.InstanceNorm3d(widths[k + 1]))
        self.conv_5 = Conv3d(widths[4], latent_dim, 4, stride=1, padding=0, bias=True)

    def forward(self, coarse: torch.Tensor) -> torch.Tensor:
        h = F.pad(coarse, (self.pad,) * 6)
        for k in range(1, 5):
            h = F.leaky_relu(getattr(self, f"in_{k}")(getattr(self, f"conv_{k}")(h)), self.slope)
        return self.conv_5(h).flatten(1)


class NWDGenerator(nn.Module):
    """The ε-model of an imported model: ``conditional`` (with an encoder) for rows with a code,
    ``unconditional`` for rows without; either may be absent, and a row that needs the missing one is a
    clear :class:`InvalidRequest`."""

    def __init__(self, conditional: NWDUNet | None = None, unconditional: NWDUNet | None = None) -> None:
        super().__init__()
        if conditional is None and unconditional is None:
            raise ValueError("an NWD generator needs at least one U-Net")
        self.conditional = conditional
        self.unconditional = unconditional

    def res_blocks(self) -> list[NWDResBlock]:
        return self.conditional.res_blocks() if self.conditional is not None else []

    def latent_projections(self, z: torch.Tensor) -> list[torch.Tensor]:
        if self.conditional is None:
            raise InvalidRequest("this model was imported without the conditional generator and encoder")
        return self.conditional.latent_projections(z)

    def forward(self, x: torch.Tensor, t: torch.Tensor, z: torch.Tensor | None = None,
                z_mask: torch.Tensor | None = None, z_proj: list[torch.Tensor] | None = None) -> torch.Tensor:
        """``z_mask`` 1 marks rows with a code (all rows when z or z_proj is given without a mask)."""
        has_code = z is not None or z_proj is not None
        if z_mask is None or not has_code:  # one U-Net for the batch, known without reading the mask back
            return self._conditional(x, t, z, z_proj) if has_code else self._unconditional(x, t)
        rows = z_mask > 0.5
        if bool(rows.all()):
            return self._conditional(x, t, z, z_proj)
        if not bool(rows.any()):
            return self._unconditional(x, t)
        idx, rest = rows.nonzero()[:, 0], (~rows).nonzero()[:, 0]
        cond = self._conditional(x[idx], t[idx], z[idx] if z is not None else None,
                                 [p[idx] for p in z_proj] if z_proj is not None else None)
        uncond = self._unconditional(x[rest], t[rest])
        out = torch.empty(x.shape, dtype=cond.dtype, device=x.device)  # bf16 under autocast
        out[idx], out[rest] = cond, uncond.to(cond.dtype)
        return out

    def _conditional(self, x: torch.Tensor, t: torch.Tensor, z: torch.Tensor | None,
                     z_proj: list[torch.Tensor] | None) -> torch.Tensor:
        if self.conditional is None:
            raise InvalidRequest("this model was imported without the conditional generator and encoder, so it "
                                 "cannot sample from a shape code; import it with --encoder")
        return self.conditional(x, t, z, z_proj)

    def _unconditional(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        if self.unconditional is None:
            raise InvalidRequest("this model holds only the conditional generator, so it cannot sample without a "
                                 "shape code (generate, seed sources); import it with --unconditional G.pth too")
        return self.unconditional(x, t)
