"""``wavediff import-nwd``: the authors' released ``.pth`` checkpoints → a wavediff model folder.

A checkpoint is untrusted input: it is read with ``torch.load(weights_only=True)``, which unpickles
tensors and plain containers only and never runs pickled code. Every tensor must land on a parameter of
the re-implemented architecture (:mod:`.nwd`) with its exact shape; a file with missing, unexpected or
mis-shaped tensors is refused with a message that names them. The autoencoder file also holds its
decoder, which serving does not need: exactly its ``decoder.*`` tensors are ignored, and the report says so.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from datetime import date
from pathlib import Path

import torch
from torch import nn

from wavediff.models.config import EncoderConfig, Preset, get_preset
from wavediff.models.errors import InvalidCheckpoint
from wavediff.models.nn.checkpoint import build_networks, save_checkpoint

WG_REPO = "https://github.com/edward1997104/Wavelet-Generation"
WI_REPO = "https://github.com/hujingyucd/Wavelet-Inversion"
LATENT_DIM = 256  # Wavelet-Inversion's ae_z_dim
_SHOWN = 6  # names listed per problem in a refusal


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of a ``.pth`` state_dict, DataParallel's ``module.`` prefix stripped."""
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise InvalidCheckpoint(f"{path}: no such file") from exc
    except Exception as exc:  # UnpicklingError (unsafe or foreign objects), truncated zip, not a torch file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InvalidCheckpoint(f"{path.name}: not a readable weights-only torch checkpoint ({first[:200]})") from exc
    if not isinstance(obj, dict) or not obj:
        raise InvalidCheckpoint(f"{path.name}: expected a state_dict (a mapping of names to tensors)")
    bad = [k for k, v in obj.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise InvalidCheckpoint(f"{path.name}: entries that are not tensors: {_names(bad)}")
    return {k.removeprefix("module."): v for k, v in obj.items()}


def _names(names: list[str]) -> str:
    more = f" (+{len(names) - _SHOWN} more)" if len(names) > _SHOWN else ""
    return ", ".join(sorted(names)[:_SHOWN]) + more


def load_into(module: nn.Module, tensors: dict[str, torch.Tensor], source: str) -> None:
    """Copy every tensor into ``module``; refuse missing, unexpected or mis-shaped ones by name."""
    own = module.state_dict()
    missing = [k for k in own if k not in tensors]
    unexpected = [k for k in tensors if k not in own]
    shaped = [f"{k} {tuple(tensors[k].shape)} != {tuple(own[k].shape)}" for k in own
              if k in tensors and tensors[k].shape != own[k].shape]
    problems = [f"{label} {_names(names)}" for label, names in
                (("missing", missing), ("unexpected", unexpected), ("mis-shaped", shaped)) if names]
    if problems:
        raise InvalidCheckpoint(f"{source}: does not match the expected architecture: " + "; ".join(problems))
    module.load_state_dict({k: v.to(own[k].dtype) for k, v in tensors.items()})


def nwd_preset(base: str = "nwd", conditional: bool = False, unconditional: bool = False,
               category: str = "chair") -> Preset:
    """The preset of an imported model: the conditional generator and encoder when ``conditional``."""
    preset = get_preset(base)
    g = preset.generator
    if conditional:
        width = g.base_channels
        preset = preset.with_(generator=replace(g, latent_dim=LATENT_DIM),
                              encoder=EncoderConfig((width // 2, width, 2 * width, 4 * width, LATENT_DIM), LATENT_DIM),
                              extra={**preset.extra, "unconditional": unconditional})
    return preset.with_(category=category)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def import_nwd(generator: Path, detail: Path, out: Path, encoder: Path | None = None,
               unconditional: Path | None = None, category: str = "chair", preset: str = "nwd") -> dict:
    """Convert the authors' files into a model folder at ``out``; returns the import report.

    With ``encoder`` (their ``VoxelAutoEncoder`` file) ``generator`` is read as Wavelet-Inversion's
    conditional U-Net; ``unconditional`` adds Wavelet-Generation's generator for sampling without a code.
    """
    if unconditional is not None and encoder is None:
        raise InvalidCheckpoint("--unconditional goes with --encoder (without it, --generator is the unconditional "
                                "one)")
    conditional = encoder is not None
    spec = nwd_preset(preset, conditional, unconditional is not None, category)
    nets = build_networks(spec)
    gen = nets["generator"]
    sources: dict[str, Path] = {"generator": Path(generator), "detail": Path(detail)}
    load_into(gen.conditional if conditional else gen.unconditional, read_state_dict(Path(generator)),
              Path(generator).name)
    if unconditional is not None:
        sources["unconditional"] = Path(unconditional)
        load_into(gen.unconditional, read_state_dict(Path(unconditional)), Path(unconditional).name)
    load_into(nets["detail"], read_state_dict(Path(detail)), Path(detail).name)
    ignored: list[str] = []
    if encoder is not None:
        sources["encoder"] = Path(encoder)
        tensors = read_state_dict(Path(encoder))
        ignored = sorted(k for k in tensors if k.startswith("decoder."))
        kept = {k.removeprefix("encoder."): v for k, v in tensors.items() if not k.startswith("decoder.")}
        load_into(nets["encoder"], kept, Path(encoder).name)
    out = Path(out)
    spec = spec.with_(extra={**spec.extra, "imported": {role: p.name for role, p in sources.items()}})
    save_checkpoint(out, spec, nets)
    report = {"out": str(out), "preset": spec.name, "category": category, "conditional": conditional,
              "unconditional": gen.unconditional is not None,
              "files": {role: {"name": p.name, "sha256": _sha256(p), "bytes": p.stat().st_size}
                        for role, p in sources.items()},
              "ignored": {"count": len(ignored), "why": "the autoencoder's decoder (serving needs only the encoder)"}
              if ignored else None}
    (out / "README.md").write_text(model_card(report))
    (out / "import.json").write_text(json.dumps(report, indent=1))
    return report


def model_card(report: dict) -> str:
    """Provenance of an imported model folder, for its README."""
    rows = "\n".join(f"| {role} | `{f['name']}` | {f['bytes']:,} | `{f['sha256']}` |"
                     for role, f in report["files"].items())
    jobs = ("generate, invert and the four manipulation types" if report["conditional"] and report["unconditional"]
            else "invert and the manipulation types with handle or mesh sources (no generate: import with "
                 "--unconditional for that)" if report["conditional"]
            else "generate (invert and manipulation need the encoder and the conditional generator)")
    ignored = (f"\n{report['ignored']['count']} tensors of the autoencoder file were ignored: "
               f"{report['ignored']['why']}.\n" if report["ignored"] else "")
    return f"""# Model card: `{Path(report['out']).name}` (imported NWD, category `{report['category']}`)

Imported on {date.today().isoformat()} with `wavediff import-nwd` from the checkpoints released by the authors of
Neural Wavelet-domain Diffusion (Hui et al., SIGGRAPH Asia 2022; Hu, Hui, Liu, Li, Fu, ACM TOG 2023):
- unconditional generator and detail predictor: {WG_REPO} (README, "pre-trained models");
- conditional generator and autoencoder (inversion): {WI_REPO} (README, "Inference").

| role | source file | bytes | sha256 |
|---|---|---|---|
{rows}
{ignored}
**Licence.** Both repositories' code is MIT-licensed (their `LICENSE` files). Their READMEs distribute the
weights through Google Drive links and state no separate licence for them; check with the authors before
redistributing these files or models derived from them. wavediff does not bundle them.

**What it serves.** TSDF 256³ (`linspace(-1, 1, 256)`, clip ±0.1), bior6.8 Laplacian pyramid with J = 3: the
generator samples the 46³ coarse volume, the detail predictor adds the 76³ detail, the finer details are
zero, and marching cubes gives a mesh in the [-1, 1] frame. Job types: {jobs}.
"""
