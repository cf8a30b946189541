"""Random-init networks in the authors' architectures, saved as their trainer saves them: the files that
``import-nwd`` reads, for tests that must not depend on the released checkpoints."""

from __future__ import annotations

from pathlib import Path

import torch


def write_authors_files(folder: Path, preset: str = "nwd-tiny", conditional: bool = False) -> dict[str, Path]:
    """Write ``generator.pth`` and ``detail.pth`` (plus, with ``conditional``, the conditional U-Net as
    ``generator.pth``, ``unconditional.pth`` and the encoder as ``ae.pth``) into ``folder``, with
    DataParallel's ``module.`` prefix as the authors' trainer saves them.

    Their output convs are zero with the generators' bias at 3, as the authors' zero-initialised output
    layers plus a bias: every ε̂ is then the constant 3, so deterministic sampling returns (x_T − 3)·c and
    the shapes are a few dozen blobs (tens of thousands of faces) instead of a random field's millions."""
    from wavediff.models.nn.checkpoint import build_networks
    from wavediff.models.nn.nwd_import import nwd_preset

    torch.manual_seed(0)
    nets = build_networks(nwd_preset(preset, conditional=conditional, unconditional=conditional))
    gen = nets["generator"]
    unets = {"generator": gen.conditional, "unconditional": gen.unconditional} if conditional else \
        {"generator": gen.unconditional}
    with torch.no_grad():
        for unet in unets.values():
            unet.out[2].weight.zero_()
            unet.out[2].bias.fill_(3.0)
        nets["detail"].out[2].weight.zero_()
        nets["detail"].out[2].bias.zero_()
    files = {name: folder / f"{name}.pth" for name in [*unets, "detail"]}
    for name, module in [*unets.items(), ("detail", nets["detail"])]:
        torch.save({f"module.{k}": v for k, v in module.state_dict().items()}, files[name])
    if conditional:
        files["encoder"] = folder / "ae.pth"
        torch.save({f"encoder.{k}": v for k, v in nets["encoder"].state_dict().items()}, files["encoder"])
    return files
