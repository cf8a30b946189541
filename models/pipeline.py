"""The inference façade: load the networks once, then generate / invert batches of shapes.

Data flow: noise ─sampler(generator, z?)─> coarse C ─detail predictor─> D ─inverse wavelet─> TSDF
─marching cubes─> mesh. The worker calls this and nothing below it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import trimesh
from torch import nn

from models import wavelet
from models.checkpoint import build_networks, load_checkpoint, save_checkpoint
from models.codes import ShapeCode
from models.config import Preset, get_preset
from models.diffusion import Schedule, make_generators, per_sample_noise
from models.errors import Canceled, InvalidMesh, InvalidRequest
from models.meshing import volume_to_mesh
from models.samplers import DEFAULT_STEPS, SAMPLERS, invert_ddim, make_sampler, sample

ProgressFn = Callable[[str, int, int], "bool | None"]
REFINE_TARGETS = ("projections", "latent")
NOISE_MODES = ("inverted", "seed")  # start from each code's own x_T, or from the seed's noise (the paper)
# DDIM inversion steps: 50 gives back a held-out chair's coarse volume within 1.3 (L2, scaled units) when
# sampled with 100 DDIM steps, where two chairs are 38 apart (benchmarks/bench_noise.py); 20 gave 2.7.
# The worker uses min(NOISE_STEPS, the job's steps): a fast job gets a fast inversion.
NOISE_STEPS = 50
BUNDLED = Path(__file__).resolve().parent / "weights" / "chair"


@dataclass
class GeneratedShape:
    mesh: trimesh.Trimesh
    seed: int
    code: ShapeCode | None = None
    coarse: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class InversionResult:
    mesh: trimesh.Trimesh
    code: ShapeCode
    chamfer: float
    timings: dict[str, float] = field(default_factory=dict)
    refine_losses: list[float] = field(default_factory=list)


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


def check_progress(progress: ProgressFn | None, stage: str, step: int, total: int) -> None:
    """Report progress; a callback returning ``False`` cancels (raises :class:`Canceled`)."""
    if progress is not None and progress(stage, step, total) is False:
        raise Canceled(f"canceled during {stage}")


class Pipeline:
    """Owns the networks, the device and the seeds; every method works on a batch."""

    def __init__(self, preset: Preset, nets: dict[str, nn.Module], device: str = "cpu",
                 detail_backend: str = "torch", name: str | None = None, source: Path | None = None):
        self.preset = preset
        self.device = device
        self.nets = {k: v.to(device).eval() for k, v in nets.items()}
        self.schedule = Schedule(preset.timesteps, preset.beta_start, preset.beta_end)
        self.name = name or f"{preset.category}-{preset.name}"
        self.source = source
        self.detail_backend = detail_backend
        self._onnx_session = None
        if detail_backend == "onnx":
            self._onnx_session = self._make_onnx_session()
        elif detail_backend != "torch":
            raise ValueError("detail_backend must be 'torch' or 'onnx'")

    @property
    def coarse_range(self) -> tuple[float, float] | None:
        """Range of the scaled training coarse volumes (recorded at export); x̂₀ is clamped to it."""
        r = self.preset.extra.get("coarse_range")
        return (float(r[0]), float(r[1])) if r else None

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None, device: str = "cpu", detail_backend: str = "torch") -> Pipeline:
        """Load a checkpoint folder (``None`` = the bundled model)."""
        path = Path(path) if path is not None else BUNDLED
        preset, nets = load_checkpoint(path, device=device)
        return cls(preset, nets, device=device, detail_backend=detail_backend, name=path.name, source=path)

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
        return cls(p, nets, device=device, name=f"random-{p.name}")

    def save(self, path: str | Path, half: bool = False) -> Path:
        return save_checkpoint(path, self.preset, self.nets, half=half)

    @property
    def info(self) -> dict:
        p = self.preset
        return {"name": self.name, "preset": p.name, "category": p.category, "resolution": p.resolution,
                "levels": p.levels, "coarse_size": p.coarse_size, "detail_size": p.detail_size,
                "has_encoder": "encoder" in self.nets, "has_detail": "detail" in self.nets,
                "samplers": list(SAMPLERS), "default_sampler": p.default_sampler,
                "default_steps": p.default_steps, "sampler_steps": self.sampler_steps,
                "detail_backend": self.detail_backend}

    @property
    def sampler_steps(self) -> dict[str, int]:
        """Default step count per sampler; the model's default sampler uses the model's own."""
        return {**DEFAULT_STEPS, self.preset.default_sampler: self.preset.default_steps}

    # -- building blocks ------------------------------------------------------------------------
    def eps(self, x: torch.Tensor, t: torch.Tensor, z: torch.Tensor | None = None,
            z_mask: torch.Tensor | None = None, z_proj: list[torch.Tensor] | None = None) -> torch.Tensor:
        """The ε-model: the generator, plus the Gaussian-prior term when the model has one."""
        out = self.nets["generator"](x, t, z, z_mask, z_proj)
        if "prior" in self.nets:
            out = out + self.nets["prior"].eps(x, t, self.schedule)
        return out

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
            z[k] = torch.as_tensor(np.asarray(code.z), dtype=torch.float32)
            if code.offset is not None:
                offset[k] = torch.as_tensor(np.asarray(code.offset), dtype=torch.float32)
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
        return code_noise(per_sample_noise(make_generators(seeds, self.device), (1, c, c, c), self.device), codes)

    def sample_coarse(self, seeds: Sequence[int], sampler: str = "ddpm", steps: int = 100, eta: float = 0.0,
                      codes: Sequence[ShapeCode | None] | None = None,
                      progress: ProgressFn | None = None, use_noise: bool = False) -> torch.Tensor:
        """Scaled coarse volumes (B,1,C,C,C) in the networks' units, conditioned on one code per seed;
        with ``use_noise``, rows whose code has an x_T start from it (see :meth:`start_noise`)."""
        s = make_sampler(sampler, self.schedule, steps, eta, clip=self.coarse_range)
        c = self.preset.coarse_size
        x_T = self.start_noise(seeds, codes) if use_noise else None
        return sample(self.eps_fn(codes), (1, c, c, c), seeds, s, device=self.device, progress=progress, x_T=x_T)

    def invert_noise(self, coarse_scaled: torch.Tensor, codes: Sequence[ShapeCode | None],
                     progress: ProgressFn | None = None, steps: int = NOISE_STEPS) -> list[ShapeCode | None]:
        """The codes with their x_T: DDIM inversion of each scaled coarse volume under its code, so that
        deterministic DDIM from x_T gives the volume back. ``None`` codes stay ``None``."""
        x_T = invert_ddim(self.eps_fn(codes), coarse_scaled.to(self.device), self.schedule, steps, progress)
        return [None if code is None else code.with_noise(x.cpu().numpy()) for code, x in zip(codes, x_T,
                                                                                                   strict=True)]

    @torch.no_grad()
    def predict_detail(self, coarse_scaled: torch.Tensor) -> torch.Tensor | None:
        """D (unscaled) from the scaled coarse volume, by torch or onnxruntime."""
        from models.train import detail_input

        if "detail" not in self.nets:
            return None
        x = detail_input(coarse_scaled, self.preset.detail_size)
        if self._onnx_session is not None:
            out = self._onnx_session.run(None, {"coarse_up": x.cpu().numpy().astype(np.float32)})[0]
            d = torch.from_numpy(out).to(self.device)
        else:
            d = self.nets["detail"](x)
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
        """Normalised mesh → TSDF at the preset's grid → coarse volume (1,1,C,C,C), unscaled."""
        from models.tsdf import compute_tsdf

        p = self.preset
        sdf = compute_tsdf(mesh, p.resolution, p.clip)
        with torch.no_grad():
            pyr = wavelet.decompose(torch.from_numpy(sdf)[None, None].to(self.device), p.levels, p.wavelet)
        return pyr.coarse

    # -- jobs -----------------------------------------------------------------------------------
    def generate(self, seeds: Sequence[int], sampler: str = "ddpm", steps: int = 100, eta: float = 0.0,
                 progress: ProgressFn | None = None, use_detail: bool = True,
                 codes: Sequence[ShapeCode] | None = None, use_noise: bool = False) -> list[GeneratedShape]:
        """One batch of shapes; shape k depends only on seeds[k] (per-sample noise) and codes[k]
        (``use_noise``: its x_T, when it has one).

        Unconditional shapes get the code z = Enc(C) and, from a deterministic sampler, the seed's noise
        as their x_T: sampling from it under z comes back to nearly the same shape, since z conditions
        weakly, so such a shape is an interpolation endpoint as it is."""
        seeds = [int(s) for s in seeds]
        t0 = time.perf_counter()
        coarse = self.sample_coarse(seeds, sampler, steps, eta, codes=codes, progress=progress,
                                    use_noise=use_noise)
        t1 = time.perf_counter()
        check_progress(progress, "detail", 0, 1)
        volumes = self.decode(coarse, use_detail=use_detail)
        if codes is None and "encoder" in self.nets:  # every shape gets a reusable code
            codes = self.codes_of_coarse(coarse)
            if not make_sampler(sampler, self.schedule, steps, eta).stochastic:  # x_T determines the shape
                codes = [code.with_noise(x.cpu().numpy()) for code, x in zip(codes, self.start_noise(seeds),
                                                                             strict=True)]
        t2 = time.perf_counter()
        out = []
        for k, s in enumerate(seeds):
            check_progress(progress, "meshing", k, len(seeds))
            tm = time.perf_counter()
            mesh = volume_to_mesh(volumes[k])
            timings = {"sampling": (t1 - t0) / len(seeds), "detail": (t2 - t1) / len(seeds),
                       "meshing": time.perf_counter() - tm}
            out.append(GeneratedShape(mesh, s, codes[k] if codes is not None else None,
                                      coarse[k, 0].cpu().numpy(), timings))
        check_progress(progress, "meshing", len(seeds), len(seeds))
        return out

    def refine_latent(self, coarse: torch.Tensor, z0: torch.Tensor, steps: int, lr: float = 5e-2, seed: int = 0,
                      progress: ProgressFn | None = None) -> tuple[ShapeCode, list[float]]:
        """Shape-guided refinement: Adam on z of the training loss with x₀ = C, networks frozen."""
        z = z0.detach().clone().to(self.device).requires_grad_(True)
        losses = self._refine([z], lambda x, t: self.eps(x, t, z), coarse, steps, lr, seed, progress)
        return ShapeCode(z.detach()[0].cpu().numpy()), losses

    def refine_projections(self, coarse: torch.Tensor, z0: torch.Tensor, steps: int, lr: float = 5e-2,
                           seed: int = 0, progress: ProgressFn | None = None) -> tuple[ShapeCode, list[float]]:
        """The authors' later variant, and the default: z stays the encoder's, and Adam refines an offset
        to every block's projection of z (more freedom than z alone; see :mod:`models.codes`)."""
        base = ShapeCode(z0.detach()[0].cpu().numpy())
        offset = torch.zeros(1, sum(self.offset_sizes), device=self.device, requires_grad=True)
        proj0, _ = self.conditioning([base])

        def eps(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            parts = offset.split(self.offset_sizes, dim=1)
            return self.eps(x, t, z_proj=[p + o for p, o in zip(proj0, parts, strict=True)])

        losses = self._refine([offset], eps, coarse, steps, lr, seed, progress)
        return ShapeCode(base.z, offset.detach()[0].cpu().numpy()), losses

    def code_of_mesh(self, mesh: trimesh.Trimesh, refine_steps: int = 400, refine_target: str = "projections",
                     seed: int = 0, progress: ProgressFn | None = None, with_noise: bool = True,
                     noise_steps: int = NOISE_STEPS) -> tuple[ShapeCode, list[float], dict]:
        """A normalised mesh's code: z = Enc(C), then ``refine_steps`` of shape-guided refinement of
        ``refine_target``, then (``with_noise``) its x_T by DDIM inversion under that code; also the
        refinement losses and the seconds of each phase."""
        if refine_target not in REFINE_TARGETS:
            raise InvalidRequest(f"refine_target must be one of {REFINE_TARGETS}")
        t0 = time.perf_counter()
        check_progress(progress, "encoding", 0, 1)
        coarse = self.coarse_of_mesh(mesh)
        z = self.encode(coarse)
        timings = {"encoding": time.perf_counter() - t0}
        code, losses = ShapeCode(z[0].cpu().numpy()), []
        if refine_steps > 0:
            t0 = time.perf_counter()
            refine = self.refine_projections if refine_target == "projections" else self.refine_latent
            code, losses = refine(coarse, z, refine_steps, seed=seed, progress=progress)
            timings["refine"] = time.perf_counter() - t0
        if with_noise:
            t0 = time.perf_counter()
            code = self.invert_noise(coarse * self.preset.coarse_scale, [code], progress, noise_steps)[0]
            timings["noise"] = time.perf_counter() - t0
        return code, losses, timings

    def _refine(self, params: list[torch.Tensor], eps: Callable, coarse: torch.Tensor, steps: int, lr: float,
                seed: int, progress: ProgressFn | None) -> list[float]:
        from models.diffusion import training_loss

        g = torch.Generator(device=self.device)
        g.manual_seed(seed)
        opt = torch.optim.Adam(params, lr=lr)
        x0 = coarse.to(self.device) * self.preset.coarse_scale
        gen = self.nets["generator"]
        gen.requires_grad_(False)
        losses = []
        try:
            for i in range(steps):
                check_progress(progress, "refine", i, steps)
                loss = training_loss(eps, x0, self.schedule, generator=g)
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(float(loss.detach()))
        finally:
            gen.requires_grad_(True)
        return losses

    def invert(self, mesh_bytes: bytes | trimesh.Trimesh, file_type: str | None = None, seed: int = 0,
               sampler: str = "ddim", steps: int = 100, refine_steps: int = 400,
               refine_target: str = "projections", progress: ProgressFn | None = None,
               noise: str = "inverted", noise_steps: int = NOISE_STEPS) -> InversionResult:
        """Uploaded mesh → code (``code_of_mesh``) → conditional sampling → mesh, with Chamfer.

        ``noise='inverted'`` samples by deterministic DDIM from the shape's own x_T (``sampler`` must
        then be ddim): the output is the input as the model can represent it. ``'seed'`` is the paper's
        conditional sampling from the seed's noise, where only the code carries the shape."""
        from models.evaluation import chamfer_distance, sample_surface
        from models.mesh_io import load_normalized, normalize_mesh

        check_noise_mode(noise, sampler)
        mesh_in = (normalize_mesh(mesh_bytes) if isinstance(mesh_bytes, trimesh.Trimesh)
                   else load_normalized(mesh_bytes, file_type=file_type))
        code, losses, t = self.code_of_mesh(mesh_in, refine_steps, refine_target, seed, progress,
                                            noise_steps=noise_steps)
        shape = self.generate([seed], sampler, steps, progress=progress, codes=[code],
                              use_noise=noise == "inverted")[0]
        t.update(shape.timings)
        cd = chamfer_distance(sample_surface(mesh_in, 2048, seed=0), sample_surface(shape.mesh, 2048, seed=0))
        return InversionResult(shape.mesh, code, float(cd), t, losses)

    # -- ONNX -------------------------------------------------------------------------------------
    def _make_onnx_session(self):
        from models.onnx_export import detail_session

        return detail_session(self)
