"""The inference façade: load the networks once, then sample batches of shapes.

Data flow: noise ─sampler(generator, z?)─> coarse C ─detail predictor─> D ─inverse wavelet─> TSDF
─marching cubes─> mesh. Inversion (mesh → code) builds on it in :mod:`.inversion`, manipulation in
:mod:`.manipulation`; the worker calls these and nothing below them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import trimesh
from torch import nn

from wavediff.client.contract import (
    INVERSION_DEPTH,
    INVERSION_ITERS,
    INVERSION_LOW_NOISE_FACTOR,
    INVERSION_TOLERANCE,
    ITERATED_INVERSION_STEPS,
    ModelCard,
)
from wavediff.models.config import Preset, get_preset
from wavediff.models.diffusion.samplers import DEFAULT_STEPS, SAMPLERS, Sampler, invert_ddim, make_sampler, sample
from wavediff.models.diffusion.schedule import Schedule, make_generators, per_sample_noise
from wavediff.models.errors import InvalidMesh, InvalidRequest
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.nn.checkpoint import BUNDLED, build_networks, load_checkpoint, save_checkpoint
from wavediff.models.nn.networks import detail_input
from wavediff.models.precision import resolve_precision
from wavediff.models.progress import ProgressFn, check_progress
from wavediff.models.representation import wavelet
from wavediff.models.representation.meshing import volume_to_mesh

__all__ = ["BUNDLED", "NOISE_FIXED_POINT", "NOISE_MODES", "NOISE_STEPS", "GeneratedShape", "Pipeline",
           "check_noise_mode", "code_noise"]

NOISE_MODES = ("inverted", "seed")  # start from each code's own x_T, or from the seed's noise (the paper)
# Plain DDIM inversion steps: 50 gives back a held-out chair's coarse volume within 1.3 (L2, scaled units)
# when sampled with 100 DDIM steps, where two chairs are 38 apart (benchmarks/bench_noise.py); 20 gave 2.7.
# An iterated inversion converges at each step, so it takes fewer (ITERATED_INVERSION_STEPS, the contract's).
# A job never inverts with more steps than it samples with (Pipeline.noise_steps).
NOISE_STEPS = 50
# Most fixed-point iterations per DDIM inversion step (models.diffusion.samplers.invert_ddim),
# Anderson-accelerated (NOISE_DEPTH, no extra call) and ended once ε̂ settles (NOISE_TOLERANCE), the two
# lowest-noise steps allowed NOISE_LOW_NOISE_FACTOR times as many: with the return unclamped they cut the mean
# CD of inverting the 20 real chairs of benchmarks/bench_invert_real.py from 3.78 (plain) to 0.66 against
# their visible surfaces, in fewer network calls than plain inversion at 50 steps (client.contract).
NOISE_FIXED_POINT = INVERSION_ITERS
NOISE_DEPTH = INVERSION_DEPTH
NOISE_LOW_NOISE_FACTOR = INVERSION_LOW_NOISE_FACTOR
NOISE_TOLERANCE = INVERSION_TOLERANCE


@dataclass
class GeneratedShape:
    mesh: trimesh.Trimesh
    seed: int
    code: ShapeCode | None = None
    coarse: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)
    volume: np.ndarray | None = None  # the decoded TSDF, only where asked (``keep_volume``): N³ floats a shape


def code_noise(x_T: torch.Tensor, codes: Sequence[ShapeCode | None] | None) -> torch.Tensor:
    """``x_T`` with each row replaced by its code's own noise, where the code has one."""
    x = x_T.clone()
    for k, code in enumerate(codes or []):
        if code is not None and code.noise is not None:
            x[k] = torch.as_tensor(code.noise, device=x.device, dtype=x.dtype)
    return x


def check_noise_mode(noise: str, sampler: str) -> None:
    """Starting from a shape's own x_T only makes sense for the deterministic sampler that inverted it."""
    if noise not in NOISE_MODES:
        raise InvalidRequest(f"noise must be one of {NOISE_MODES}")
    if noise == "inverted" and sampler != "ddim":
        raise InvalidRequest(f"noise='inverted' needs the deterministic sampler 'ddim' (η = 0), not {sampler!r}; "
                             "or send noise='seed'")


def serving_layout(device: str, precision: str) -> torch.memory_format:
    """The memory format the generator and detail predictor serve in: channels-last on the CPU and in bf16.
    In fp32 (``benchmarks/bench_layout.py``) an invert job of the bundled models is 1.05-1.12× faster with
    AVX2, the CPUs where ``precision=auto`` serves fp32, and the paper's networks forward 1.15× / 1.02×
    (generator / detail) faster there; with AVX-512, where ``auto`` serves bf16, fp32 shows no clear
    difference. bf16 is faster channels-last (``benchmarks/bench_nwd_speed.py``). fp32 on CUDA was not
    measured and stays contiguous."""
    on_cpu = torch.device(device).type == "cpu"
    return torch.channels_last_3d if on_cpu or precision == "bf16" else torch.contiguous_format


class Pipeline:
    """Owns the networks, the device and the seeds; every method works on a batch."""

    def __init__(self, preset: Preset, nets: dict[str, nn.Module], device: str = "cpu",
                 detail_backend: str = "torch", name: str | None = None, source: Path | None = None,
                 precision: str = "auto", recon: dict[str, nn.Module] | None = None):
        self.preset = preset
        self.recon = {k: v.to(device).eval() for k, v in (recon or {}).items()}  # input kind → encoder
        self.device = device
        # auto: the model's measured default (Preset.default_precision) where bf16 is fast, else fp32
        self.precision = precision = resolve_precision(precision, device, auto=preset.default_precision)
        self.nets = {k: v.to(device).eval() for k, v in nets.items()}
        self.join_gaps = preset.join_gaps  # what mesh() joins with; a job may change it (joining)
        self.mesh_upsample = 1  # what mesh() smooths with (volume_to_mesh's upsample); invert jobs raise it
        self.set_layout(serving_layout(device, precision))
        self.schedule = Schedule(preset.timesteps, preset.beta_start, preset.beta_end)
        self.noise_depth = NOISE_DEPTH  # benchmarks compare other inversions
        self.noise_low_noise_factor = NOISE_LOW_NOISE_FACTOR
        self.iterated_noise_steps = ITERATED_INVERSION_STEPS
        self.noise_tolerance = NOISE_TOLERANCE
        # Off: stopping a stalled step saved 8% of the calls on the real chairs but cut a converging table's
        # iterations short (docs/inversion_real.md); benchmarks set both to compare it.
        self.noise_stall, self.noise_stall_above = 0.0, 0.0
        self.name = name or f"{preset.category}-{preset.name}"
        self.source = source
        self.detail_backend = detail_backend
        self._onnx_session = None
        if detail_backend == "onnx":
            from wavediff.models.inference.onnx import detail_session

            self._onnx_session = detail_session(self.nets["detail"], preset.detail_size, source)
        elif detail_backend != "torch":
            raise ValueError("detail_backend must be 'torch' or 'onnx'")

    def set_layout(self, fmt: torch.memory_format) -> None:
        """Put the generator and the detail predictor (where present) in memory format ``fmt``; the pipeline
        serves in :func:`serving_layout`'s, and benchmarks and tests compare others."""
        for role in ("generator", "detail"):
            if role in self.nets:
                self.nets[role].to(memory_format=fmt)

    @property
    def coarse_range(self) -> tuple[float, float] | None:
        """Range of the scaled training coarse volumes (recorded at export); x̂₀ is clamped to it."""
        r = self.preset.extra.get("coarse_range")
        return (float(r[0]), float(r[1])) if r else None

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None, device: str = "cpu", detail_backend: str = "torch",
             precision: str = "auto") -> Pipeline:
        """Load a checkpoint folder (``None`` = the bundled model)."""
        path = Path(path) if path is not None else BUNDLED
        from wavediff.models.nn.recon import load_recon

        preset, nets = load_checkpoint(path, device=device)
        return cls(preset, nets, device=device, detail_backend=detail_backend, name=path.name, source=path,
                   precision=precision, recon=load_recon(path, device))

    @classmethod
    def random(cls, preset: str | Preset = "tiny", seed: int = 0, device: str = "cpu") -> Pipeline:
        """Random weights (tests and benchmarks). Zero-initialised output layers get small random
        weights so that the networks' outputs depend on their inputs, as a trained model's do."""
        p = get_preset(preset) if isinstance(preset, str) else preset
        torch.manual_seed(seed)
        nets = build_networks(p)
        with torch.no_grad():
            for module in nets.values():
                for prm in module.parameters():
                    if prm.dim() > 1 and not prm.any():
                        prm.normal_(0.0, 0.02)
        from wavediff.models.nn.recon import KINDS, ReconConfig, build_encoder

        recon = {k: build_encoder(ReconConfig(k, p.coarse_size, width=4)) for k in KINDS}
        return cls(p, nets, device=device, name=f"random-{p.name}", recon=recon)

    def save(self, path: str | Path, half: bool = False) -> Path:
        from wavediff.models.nn.recon import save_recon

        folder = save_checkpoint(path, self.preset, self.nets, half=half)
        for net in self.recon.values():
            save_recon(folder, net)
        return folder

    @property
    def card(self) -> ModelCard:
        """The typed card the worker publishes: what the model is and its sampling defaults."""
        p = self.preset
        return ModelCard(name=self.name, version=p.version, preset=p.name, category=p.category,
                         resolution=p.resolution, levels=p.levels, coarse_size=p.coarse_size,
                         detail_size=p.detail_size, has_encoder="encoder" in self.nets,
                         has_detail="detail" in self.nets, samplers=list(SAMPLERS),
                         default_sampler=p.default_sampler, sampler_steps=self.sampler_steps,
                         detail_backend=self.detail_backend, precision=self.precision,
                         reconstruct=sorted(self.recon) if "encoder" in self.nets else [],
                         join_gaps=p.join_gaps, invert_mesh_upsample=p.invert_mesh_upsample)

    @property
    def sampler_steps(self) -> dict[str, int]:
        """Default step count per sampler; the model's default sampler uses the model's own."""
        return {**DEFAULT_STEPS, self.preset.default_sampler: self.preset.default_steps}

    def noise_steps(self, sampling_steps: int | None = None, fixed_point: int = 0) -> int:
        """DDIM inversion steps for a job that samples with ``sampling_steps``: :data:`NOISE_STEPS` plain,
        :attr:`iterated_noise_steps` with ``fixed_point`` iterations, never more than the job's own, so a
        fast job gets a fast inversion."""
        cap = self.iterated_noise_steps if fixed_point else NOISE_STEPS
        return cap if sampling_steps is None else min(cap, int(sampling_steps))

    def make_sampler(self, name: str, steps: int, eta: float = 0.0, clamp: bool = True) -> Sampler:
        """A sampler on this model's schedule, with x̂₀ clamped to its training coarse range unless ``clamp``
        is False (a round trip from an inverted x_T: DDIM inversion does not clamp, so a clamped reverse
        process would not retrace it)."""
        return make_sampler(name, self.schedule, steps, eta, clip=self.coarse_range if clamp else None)

    # -- building blocks ------------------------------------------------------------------------
    def eps(self, x: torch.Tensor, t: torch.Tensor, z: torch.Tensor | None = None,
            z_mask: torch.Tensor | None = None, z_proj: list[torch.Tensor] | None = None) -> torch.Tensor:
        """The ε-model: the generator, plus the Gaussian-prior term when the model has one."""
        with self._autocast():
            out = self.nets["generator"](x, t, z, z_mask, z_proj).float()
        if "prior" in self.nets:
            out = out + self.nets["prior"].eps(x, t, self.schedule)
        return out

    def _autocast(self) -> AbstractContextManager[object]:
        """bf16 (or, on CUDA, fp16) autocast where the precision asks for it; no context otherwise, so that a
        device without autocast (``meta``, where tests run the networks for placement) runs as fp32 does."""
        if self.precision == "fp32":
            return nullcontext()
        dtype = torch.float16 if self.precision == "fp16" else torch.bfloat16
        return torch.autocast(torch.device(self.device).type, dtype=dtype)

    @property
    def offset_sizes(self) -> list[int]:
        """Width of each residual block's latent projection, in ``forward`` order (a code's offset splits so)."""
        return [b.latent.out_features for b in self.nets["generator"].res_blocks() if b.latent is not None]

    @torch.no_grad()
    def conditioning(self, codes: Sequence[ShapeCode | None]) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Per-block projections (W·z + b + offset) of a batch of codes, and the latent mask that makes a
        ``None`` row unconditional."""
        dim = self.preset.generator.latent_dim
        z = torch.zeros(len(codes), dim, device=self.device)
        offset = torch.zeros(len(codes), sum(self.offset_sizes), device=self.device)
        mask = torch.zeros(len(codes), device=self.device)
        for k, code in enumerate(codes):
            if code is None:
                continue
            z[k] = torch.as_tensor(np.asarray(code.z), dtype=torch.float32, device=self.device)
            if code.offset is not None:
                offset[k] = torch.as_tensor(np.asarray(code.offset), dtype=torch.float32, device=self.device)
            mask[k] = 1.0
        proj = self.nets["generator"].latent_projections(z)
        return [p + o for p, o in zip(proj, offset.split(self.offset_sizes, dim=1), strict=True)], mask

    def eps_fn(self, codes: Sequence[ShapeCode | None] | None = None) -> Callable[[torch.Tensor, torch.Tensor],
                                                                                   torch.Tensor]:
        if codes is None:
            return lambda x, t: self.eps(x, t)
        proj, mask = self.conditioning(codes)
        return lambda x, t: self.eps(x, t, z_mask=mask, z_proj=proj)

    def start_noise(self, seeds: Sequence[int], codes: Sequence[ShapeCode | None] | None = None) -> torch.Tensor:
        """x_T per row: the code's own where it has one, else the seed's."""
        c = self.preset.coarse_size
        return code_noise(per_sample_noise(make_generators(seeds), (1, c, c, c), self.device), codes)

    def sample_coarse(self, seeds: Sequence[int], sampler: str = "ddpm", steps: int = 100, eta: float = 0.0,
                      codes: Sequence[ShapeCode | None] | None = None,
                      progress: ProgressFn | None = None, use_noise: bool = False) -> torch.Tensor:
        """Scaled coarse volumes (B,1,C,C,C) in the networks' units, conditioned on one code per seed;
        with ``use_noise``, rows whose code has an x_T start from it (see :meth:`start_noise`)."""
        return self._sample(seeds, self.make_sampler(sampler, steps, eta), codes, progress,
                            self.start_noise(seeds, codes if use_noise else None))

    def _sample(self, seeds: Sequence[int], sampler: Sampler, codes: Sequence[ShapeCode | None] | None,
                progress: ProgressFn | None, x_T: torch.Tensor) -> torch.Tensor:
        c = self.preset.coarse_size
        return sample(self.eps_fn(codes), (1, c, c, c), seeds, sampler, device=self.device, progress=progress,
                      x_T=x_T)

    def invert_noise(self, coarse_scaled: torch.Tensor, codes: Sequence[ShapeCode | None],
                     progress: ProgressFn | None = None,
                     sampling_steps: int | None = None,
                     fixed_point: int | None = None) -> list[ShapeCode | None]:
        """The codes with their x_T: DDIM inversion of each scaled coarse volume under its code, so that
        deterministic DDIM from x_T gives the volume back, in :meth:`noise_steps` of the job's sampling
        steps with ``fixed_point`` iterations per step (None: :data:`NOISE_FIXED_POINT`). ``None`` codes
        stay ``None``."""
        fixed_point = NOISE_FIXED_POINT if fixed_point is None else fixed_point
        x_T = invert_ddim(self.eps_fn(codes), coarse_scaled.to(self.device), self.schedule,
                          self.noise_steps(sampling_steps, fixed_point), progress, fixed_point=fixed_point,
                          depth=self.noise_depth, tolerance=self.noise_tolerance,
                          low_noise_fixed_point=self.noise_low_noise_factor * fixed_point,
                          stall=self.noise_stall, stall_above=self.noise_stall_above)
        return [None if code is None else code.with_noise(x.cpu().numpy()) for code, x in zip(codes, x_T,
                                                                                                   strict=True)]

    @torch.no_grad()
    def predict_detail(self, coarse_scaled: torch.Tensor) -> torch.Tensor | None:
        """D (unscaled) from the scaled coarse volume, by torch or onnxruntime."""
        if "detail" not in self.nets:
            return None
        x = detail_input(coarse_scaled, self.preset.detail_size)
        if self._onnx_session is not None:
            out = self._onnx_session.run(None, {"coarse_up": x.cpu().numpy().astype(np.float32)})[0]
            d = torch.from_numpy(out).to(self.device)
        else:
            with self._autocast():
                d = self.nets["detail"](x).float()
        return d / self.preset.detail_scale

    @torch.no_grad()
    def decode(self, coarse_scaled: torch.Tensor, use_detail: bool = True) -> np.ndarray:
        """Scaled coarse → TSDF volumes (B, N, N, N): detail predictor, then the inverse pyramid."""
        p = self.preset
        coarse = coarse_scaled / p.coarse_scale
        details = {}
        if use_detail:
            d = self.predict_detail(coarse_scaled)
            if d is not None:
                details[p.levels - 1] = d
        return wavelet.reconstruct(coarse, details, p.sizes, p.wavelet)[:, 0].cpu().numpy()

    def mesh(self, volume: np.ndarray) -> trimesh.Trimesh:
        """A decoded TSDF volume → its surface, joined up to :attr:`join_gaps` and smoothed by
        :attr:`mesh_upsample` (see :mod:`~wavediff.models.representation.meshing`)."""
        return volume_to_mesh(volume, join_gaps=self.join_gaps, upsample=self.mesh_upsample)

    def joining(self, join_gaps: float | None) -> AbstractContextManager[None]:
        """Inside the block, :meth:`mesh` joins with ``join_gaps`` (None: the model's default): one job's
        setting, restored after it."""
        return self._meshing("join_gaps", self.preset.join_gaps if join_gaps is None else float(join_gaps))

    def smoothing(self, upsample: int) -> AbstractContextManager[None]:
        """Inside the block, :meth:`mesh` takes the surface from the field's cubic spline at ``upsample``× the
        grid (1: the grid's own marching cubes), restored after it."""
        return self._meshing("mesh_upsample", int(upsample))

    @contextmanager
    def _meshing(self, setting: str, value: float) -> Iterator[None]:
        before = getattr(self, setting)
        setattr(self, setting, value)
        try:
            yield
        finally:
            setattr(self, setting, before)

    @torch.no_grad()
    def encode(self, coarse: torch.Tensor) -> torch.Tensor:
        """z = Enc(C) for unscaled coarse volumes (B,1,C,C,C)."""
        if "encoder" not in self.nets:
            raise InvalidMesh("this model has no encoder, so it cannot invert shapes")
        return self.nets["encoder"](coarse.to(self.device) * self.preset.coarse_scale)

    def codes_of_coarse(self, coarse_scaled: torch.Tensor) -> list[ShapeCode]:
        """The code z = Enc(C) of each sampled (scaled) coarse volume: what a generated shape's handle holds."""
        return [ShapeCode(z) for z in self.encode(coarse_scaled / self.preset.coarse_scale).cpu().numpy()]

    def coarse_of_mesh(self, mesh: trimesh.Trimesh) -> torch.Tensor:
        """Normalised mesh → TSDF at the preset's grid (inside as its ``upload_interior``) → coarse volume
        (1,1,C,C,C), unscaled."""
        from wavediff.models.representation.tsdf import compute_tsdf

        p = self.preset
        return self.coarse_of_tsdf(compute_tsdf(mesh, p.resolution, p.clip, p.upload_interior))

    def coarse_of_tsdf(self, sdf: np.ndarray) -> torch.Tensor:
        """A TSDF on the preset's grid → coarse volume (1,1,C,C,C), unscaled."""
        p = self.preset
        if sdf.shape != (p.resolution,) * 3:
            raise ValueError(f"a TSDF of shape {sdf.shape} does not fit this model's {p.resolution}³ grid")
        with torch.no_grad():
            pyr = wavelet.decompose(torch.from_numpy(np.ascontiguousarray(sdf))[None, None].to(self.device),
                                    p.levels, p.wavelet)
        return pyr.coarse

    # -- jobs -----------------------------------------------------------------------------------
    def generate(self, seeds: Sequence[int], sampler: str = "ddpm", steps: int = 100, eta: float = 0.0,
                 progress: ProgressFn | None = None, use_detail: bool = True,
                 codes: Sequence[ShapeCode] | None = None, use_noise: bool = False,
                 clamp: bool = True, keep_volume: bool = False) -> list[GeneratedShape]:
        """One batch of shapes; shape k depends only on seeds[k] (per-sample noise) and codes[k]
        (``use_noise``: its x_T, when it has one). ``clamp``: see :meth:`make_sampler`. ``keep_volume``
        keeps each decoded TSDF on its shape, for a caller that meshes it again.

        Unconditional shapes get the code z = Enc(C) and, from a deterministic sampler, the seed's noise
        as their x_T: sampling from it under z comes back to nearly the same shape, since z conditions
        weakly, so such a shape is an interpolation endpoint as it is."""
        seeds = [int(s) for s in seeds]
        chosen = self.make_sampler(sampler, steps, eta, clamp)
        x_T = self.start_noise(seeds, codes if use_noise else None)
        t0 = time.perf_counter()
        coarse = self._sample(seeds, chosen, codes, progress, x_T)
        t1 = time.perf_counter()
        check_progress(progress, "detail", 0, 1)
        volumes = self.decode(coarse, use_detail=use_detail)
        if codes is None and "encoder" in self.nets:  # every shape gets a reusable code
            codes = self.codes_of_coarse(coarse)
            if not chosen.stochastic:  # x_T (the seed's noise) determines the shape
                codes = [code.with_noise(x.cpu().numpy()) for code, x in zip(codes, x_T, strict=True)]
        t2 = time.perf_counter()
        out = []
        for k, s in enumerate(seeds):
            check_progress(progress, "meshing", k, len(seeds))
            tm = time.perf_counter()
            mesh = self.mesh(volumes[k])
            timings = {"sampling": (t1 - t0) / len(seeds), "detail": (t2 - t1) / len(seeds),
                       "meshing": time.perf_counter() - tm}
            out.append(GeneratedShape(mesh, s, codes[k] if codes is not None else None,
                                      coarse[k, 0].cpu().numpy(), timings, volumes[k] if keep_volume else None))
        check_progress(progress, "meshing", len(seeds), len(seeds))
        return out
