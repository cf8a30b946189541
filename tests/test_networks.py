"""Networks: presets build, odd sizes, parameter counts, latent conditioning, detail at any size."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from wavediff.models.config import ENCODER_HEADS, PRESETS, Preset, UNetConfig
from wavediff.models.inference.codes import spread
from wavediff.models.nn.checkpoint import build_networks
from wavediff.models.nn.networks import Encoder, UNet3D, count_parameters


def test_paper_preset_builds_and_runs_one_forward() -> None:
    p = PRESETS["paper"]
    assert p.sizes == [256, 136, 76, 46]
    nets = build_networks(p)
    n_gen = count_parameters(nets["generator"])
    assert 30e6 < n_gen < 34e6  # ~31M + the latent projections (the authors' conditional model: 32.9M)
    torch.manual_seed(0)
    with torch.no_grad():
        x = torch.randn(1, 1, 46, 46, 46)
        z = nets["encoder"](x)
        assert z.shape == (1, 256)
        eps = nets["generator"](x, torch.tensor([500]), z)
        assert eps.shape == x.shape


def test_odd_sizes_and_detail_at_any_size() -> None:
    cfg = UNetConfig(8, (1, 2, 2, 2), 1, groups=4, time_embed=False)
    net = UNet3D(cfg)
    for n in (23, 30, 40):
        assert net(torch.randn(2, 1, n, n, n)).shape == (2, 1, n, n, n)


def test_latent_changes_output_and_none_is_unconditional() -> None:
    torch.manual_seed(0)
    cfg = UNetConfig(8, (1, 2), 1, groups=4, latent_dim=6)
    net = UNet3D(cfg)
    for prm in net.parameters():  # move away from the zero init so every path is live
        prm.data.add_(0.05 * torch.randn_like(prm))
    x, t = torch.randn(2, 1, 12, 12, 12), torch.tensor([3, 700])
    z = torch.randn(2, 6)
    a, b = net(x, t, z), net(x, t, None)
    assert not torch.allclose(a, b)
    masked = net(x, t, z, torch.zeros(2))
    torch.testing.assert_close(masked, b)
    proj = net.latent_projections(z)
    assert len(proj) == len(net.res_blocks())
    torch.testing.assert_close(net(x, t, z_proj=proj), a)  # projections of z stand in for z exactly
    proj[0] = proj[0] + 1.0
    assert not torch.allclose(net(x, t, z_proj=proj), a)


def test_encoder_pads_to_power_of_two() -> None:
    enc = Encoder(PRESETS["cpu"].encoder, 28)
    assert enc.pad_to == 64
    assert enc(torch.randn(3, 1, 28, 28, 28)).shape == (3, PRESETS["cpu"].encoder.latent_dim)


@torch.no_grad()
def test_flatten_head_keeps_inputs_apart_where_the_legacy_mean_head_washes_them_out() -> None:
    """The legacy head (instance norm over the last 2³ voxels, then a mean) collapsed when trained."""
    x = torch.randn(6, 1, 28, 28, 28, generator=torch.Generator().manual_seed(0))
    spreads = {}
    for head in ENCODER_HEADS:
        torch.manual_seed(1)
        spreads[head] = spread(Encoder(replace(PRESETS["cpu"].encoder, head=head), 28).eval()(x).numpy())
    assert spreads["flatten"] > 4 * spreads["mean"]


def test_encoder_config_written_before_the_head_field_loads_as_the_legacy_head() -> None:
    d = json.loads(PRESETS["cpu"].to_json())
    assert d["encoder"].pop("head") == "flatten"
    assert Preset.from_dict(d).encoder.head == "mean"
    with pytest.raises(ValueError, match="head"):
        replace(PRESETS["cpu"].encoder, head="max")
