"""A checkpoint is a folder: ``config.json`` (the Preset) + one ``*.safetensors`` per network.

Weights may be stored as float16 (the bundled model is) and are loaded back as float32.
"""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from wavediff.models.config import Preset
from wavediff.models.errors import ModelNotFound
from wavediff.models.nn.networks import Encoder, UNet3D

NETWORKS = ("generator", "encoder", "detail", "prior")
# The model folder shipped inside the package: what a worker serves when no --model is given.
BUNDLED = Path(__file__).resolve().parents[1] / "weights" / "chair"


def build_networks(preset: Preset) -> dict[str, nn.Module]:
    if preset.family == "nwd":
        return build_nwd_networks(preset)
    if preset.family != "wavediff":
        raise ModelNotFound(f"unknown model family {preset.family!r}")
    nets: dict[str, nn.Module] = {"generator": UNet3D(preset.generator), "detail": UNet3D(preset.detail)}
    if preset.encoder is not None:
        nets["encoder"] = Encoder(preset.encoder, preset.coarse_size)
    if preset.gaussian_prior:
        from wavediff.models.diffusion.prior import GaussianPrior

        nets["prior"] = GaussianPrior(preset.coarse_size)
    return nets


def build_nwd_networks(preset: Preset) -> dict[str, nn.Module]:
    """The authors' architectures (:mod:`.nwd`) as the pipeline's generator, detail predictor and encoder."""
    from wavediff.models.nn.nwd import NWDDetailUNet, NWDEncoder, NWDGenerator, NWDUNet

    g, d = preset.generator, preset.detail
    unet = lambda latent: NWDUNet(g.base_channels, g.channel_mult, g.num_res_blocks, g.num_heads, latent)  # noqa: E731
    conditional = unet(g.latent_dim) if g.latent_dim else None
    unconditional = unet(0) if not g.latent_dim or preset.extra.get("unconditional") else None
    nets: dict[str, nn.Module] = {
        "generator": NWDGenerator(conditional, unconditional),
        "detail": NWDDetailUNet(preset.detail_size, d.base_channels, d.channel_mult, d.num_res_blocks, d.num_heads)}
    if preset.encoder is not None:
        nets["encoder"] = NWDEncoder(preset.encoder.channels[0], preset.encoder.latent_dim, preset.coarse_size)
    return nets


def save_state(module: nn.Module, path: Path, half: bool = False) -> None:
    state = {k: (v.half() if half and v.is_floating_point() else v).contiguous().cpu()
             for k, v in module.state_dict().items()}
    save_file(state, str(path))


def load_state(module: nn.Module, path: Path) -> None:
    state = load_file(str(path))
    ref = module.state_dict()
    module.load_state_dict({k: v.to(ref[k].dtype) if k in ref else v for k, v in state.items()})


def save_checkpoint(path: Path | str, preset: Preset, nets: dict[str, nn.Module], half: bool = False) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.json").write_text(preset.to_json())
    for name, module in nets.items():
        save_state(module, path / f"{name}.safetensors", half=half)
    return path


def load_checkpoint(path: Path | str, device: str | torch.device = "cpu",
                    require: tuple[str, ...] = ("generator", "detail")) -> tuple[Preset, dict[str, nn.Module]]:
    """Load the networks a folder holds; a preset with ``gaussian_prior`` also requires ``prior``."""
    path = Path(path)
    if not (path / "config.json").is_file():
        raise ModelNotFound(f"{path} is not a wavediff checkpoint (no config.json)")
    preset = Preset.load(path / "config.json")
    nets = build_networks(preset)
    loaded: dict[str, nn.Module] = {}
    for name, module in nets.items():
        f = path / f"{name}.safetensors"
        if f.is_file():
            load_state(module, f)
            loaded[name] = module.to(device).eval()
        elif name in require or (name == "prior" and preset.gaussian_prior):
            raise ModelNotFound(f"{path} has no {name}.safetensors")
    return preset, loaded
