"""Presets: one frozen config per model family, saved as JSON beside every checkpoint."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from wavediff.models.representation import INTERIORS, MAX_UPSAMPLE, Interior
from wavediff.models.representation.wavelet import pyramid_sizes


@dataclass(frozen=True)
class UNetConfig:
    base_channels: int = 64
    channel_mult: tuple[int, ...] = (1, 2, 2, 2)
    num_res_blocks: int = 3
    attention: bool = True  # self-attention at the bottleneck
    num_heads: int = 1
    groups: int = 32
    time_embed: bool = True  # False for the detail predictor (a plain regressor)
    latent_dim: int = 0  # >0: AdaGN latent scale from z (DiffAE style)
    dropout: float = 0.0


@dataclass(frozen=True)
class EncoderConfig:
    channels: tuple[int, ...] = (32, 64, 128, 256, 256)  # 5 conv layers, kernel 4, stride 2
    latent_dim: int = 256
    # How the last 2³ feature map becomes z. "flatten": no instance norm on the last layer, all 8 voxels
    # into the linear map. "mean" (chair v1, 2026-12-13, and earlier): instance norm on every layer, then a
    # global average; it washes the input out (untrained, codes of 16 held-out chairs spread 0.08 of
    # their norm against 0.40 for "flatten") and the model trained with it collapsed to one code.
    head: str = "flatten"

    def __post_init__(self) -> None:
        if self.head not in ENCODER_HEADS:
            raise ValueError(f"encoder head must be one of {ENCODER_HEADS}, not {self.head!r}")


ENCODER_HEADS = ("flatten", "mean")


@dataclass(frozen=True)
class Preset:
    name: str
    resolution: int
    levels: int
    generator: UNetConfig
    detail: UNetConfig
    encoder: EncoderConfig | None
    wavelet: str = "bior6.8"
    clip: float = 0.1
    # Coefficients are multiplied by these before entering the networks so that the coarse volume
    # has about the paper's range (±2.3 at 256³/J=3) whatever the grid and level count.
    coarse_scale: float = 1.0
    detail_scale: float = 1.0
    timesteps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    latent_drop: float = 0.2  # fraction of training samples with z dropped → unconditional sampling
    gaussian_prior: bool = False  # ε = Gaussian-posterior ε + U-Net residual (see models.prior)
    default_sampler: str = "ddpm"
    default_steps: int = 100
    category: str = "chair"
    version: str | None = None  # a trained model's version (its card's changelog); None for a bare preset
    # "wavediff": this project's networks (models.nn.networks); "nwd": the authors' released architectures
    # (models.nn.nwd), whose generator with latent_dim > 0 is their conditional U-Net, plus an unconditional
    # one when extra["unconditional"] is true.
    family: str = "wavediff"
    # What precision="auto" serves on hardware with fast bfloat16: "bf16" only where the drift against fp32
    # was measured to be negligible for the family (benchmarks/bench_nwd_speed.py), else "fp32".
    default_precision: str = "fp32"
    # Largest iso-level offset that meshing may use to join a surface that falls into pieces
    # (models.representation.meshing); 0 is the paper's plain zero level set.
    join_gaps: float = 0.0
    # How an uploaded mesh's TSDF treats faces hidden inside the solid (compute_tsdf's ``interior``):
    # "faces", the distance to the nearest face, hidden ones included, or "visible", which ignores them.
    # Which one a model inverts best depends on the data its detail predictor learnt (its model card).
    upload_interior: Interior = "faces"
    # Invert jobs take their surface from the decoded field's cubic spline at this many times the grid
    # (models.representation.meshing's upsample; 1: the grid's own marching cubes, as generation does).
    invert_mesh_upsample: int = 1
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.upload_interior not in INTERIORS:
            raise ValueError(f"upload_interior must be one of {INTERIORS}, not {self.upload_interior!r}")
        if not 1 <= self.invert_mesh_upsample <= MAX_UPSAMPLE:
            raise ValueError(f"invert_mesh_upsample must be between 1 and {MAX_UPSAMPLE}, "
                             f"not {self.invert_mesh_upsample!r}")

    @property
    def sizes(self) -> list[int]:
        return pyramid_sizes(self.resolution, self.levels, self.wavelet)

    @property
    def coarse_size(self) -> int:
        return self.sizes[-1]

    @property
    def detail_size(self) -> int:
        return self.sizes[-2]

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_dict(cls, d: dict) -> Preset:
        d = dict(d)
        d["generator"] = UNetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d["generator"].items()})
        d["detail"] = UNetConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d["detail"].items()})
        if d.get("encoder") is not None:
            # A config written before the field existed is the collapsed "mean" head.
            d["encoder"] = EncoderConfig(**{"head": "mean", **{k: tuple(v) if isinstance(v, list) else v
                                                              for k, v in d["encoder"].items()}})
        return cls(**d)

    @classmethod
    def load(cls, path: Path | str) -> Preset:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def with_(self, **kw: object) -> Preset:
        return replace(self, **kw)


PRESETS: dict[str, Preset] = {
    # The paper: TSDF 256³, J=3 → C 46³, D 76³; ~31M-parameter generator.
    "paper": Preset(
        name="paper", resolution=256, levels=3,
        generator=UNetConfig(64, (1, 2, 2, 2), 3, latent_dim=256),
        detail=UNetConfig(64, (1, 1, 2, 4), 3, time_embed=False),
        encoder=EncoderConfig((32, 64, 128, 256, 256), 256),
    ),
    # CPU: TSDF 64³, J=2 → C 28³, D 40³; trains in about two hours on 2 cores.
    "cpu": Preset(
        name="cpu", resolution=64, levels=2,
        generator=UNetConfig(16, (1, 2, 4), 1, groups=8, latent_dim=64),
        detail=UNetConfig(8, (1, 2, 4), 1, groups=4, time_embed=False),
        encoder=EncoderConfig((8, 16, 32, 64, 64), 64),
        coarse_scale=2.8, detail_scale=10.0, gaussian_prior=True,
        default_sampler="dpmsolver", default_steps=20,  # CPU-first; --sampler ddpm --steps 100 = the paper
        default_precision="bf16",  # 3.4x on AMX, drift 1/19 of a seed change (benchmarks/bench_precision.py)
        join_gaps=0.03,  # chair: 95% of samples one piece against 52.5% at the zero level set (its model card)
    ),
    # The authors' released models (wavediff import-nwd): TSDF 256³, J=3 → C 46³, D 76³, no coefficient
    # scaling; 31 M-parameter generator (32.9 M conditional), 68 M detail predictor, 7 M encoder.
    "nwd": Preset(
        name="nwd", resolution=256, levels=3, family="nwd", default_precision="bf16",
        generator=UNetConfig(64, (1, 2, 2, 2), 3, groups=32),
        detail=UNetConfig(64, (1, 1, 2, 4), 3, groups=32, time_embed=False),
        encoder=None, default_sampler="dpmsolver", default_steps=20,
    ),
    # The same architectures at a test size: GroupNorm32 needs widths that are multiples of 32, and four
    # levels keep the bottleneck attention small (6³ and 10³ voxels, as in the paper's).
    "nwd-tiny": Preset(
        name="nwd-tiny", resolution=256, levels=3, family="nwd", default_precision="bf16",
        generator=UNetConfig(32, (1, 1, 1, 1), 1, groups=32),
        detail=UNetConfig(32, (1, 1, 1, 1), 1, groups=32, time_embed=False),
        encoder=None, default_sampler="dpmsolver", default_steps=4,
    ),
    # Tests: seconds to build, train a step and sample.
    "tiny": Preset(
        name="tiny", resolution=32, levels=2,
        generator=UNetConfig(8, (1, 2), 1, groups=4, latent_dim=16),
        detail=UNetConfig(8, (1, 2), 1, groups=4, time_embed=False),
        encoder=EncoderConfig((4, 8, 8, 16, 16), 16),
        coarse_scale=2.8, detail_scale=10.0, default_steps=10,
    ),
}


def get_preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]
