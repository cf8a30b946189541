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
from models.config import Preset, get_preset
from models.diffusion import Schedule
from models.errors import Canceled, InvalidMesh
from models.meshing import volume_to_mesh
from models.samplers import DEFAULT_STEPS, SAMPLERS, make_sampler, sample

ProgressFn = Callable[[str, int, int], "bool | None"]
BUNDLED = Path(__file__).resolve().parent / "weights" / "chair"


@dataclass
class GeneratedShape:
    mesh: trimesh.Trimesh
    seed: int
    latent: np.ndarray | None = None
    coarse: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class InversionResult:
    mesh: trimesh.Trimesh
    latent: np.ndarray
    chamfer: float
    timings: dict[str, float] = field(default_factory=dict)
    refine_losses: list[float] = field(default_factory=list)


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

    def eps_fn(self, latent: torch.Tensor | None = None,
               z_proj: list[torch.Tensor] | None = None) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        return lambda x, t: self.eps(x, t, latent, z_proj=z_proj)

    def sample_coarse(self, seeds: Sequence[int], sampler: str = "ddpm", steps: int = 100, eta: float = 0.0,
                      latent: torch.Tensor | None = None, progress: ProgressFn | None = None,
                      z_proj: list[torch.Tensor] | None = None) -> torch.Tensor:
        """Scaled coarse volumes (B,1,C,C,C) in the networks' units; ``z_proj`` (refined per-block
        projections, see ``refine_projections``) conditions in place of ``latent``."""
        s = make_sampler(sampler, self.schedule, steps, eta, clip=self.coarse_range)
        c = self.preset.coarse_size
        return sample(self.eps_fn(latent, z_proj), (1, c, c, c), seeds, s, device=self.device, progress=progress)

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
                 latent: torch.Tensor | None = None) -> list[GeneratedShape]:
        """One batch of shapes; shape k depends only on seeds[k] (per-sample noise)."""
        seeds = [int(s) for s in seeds]
        t0 = time.perf_counter()
        coarse = self.sample_coarse(seeds, sampler, steps, eta, latent=latent, progress=progress)
        t1 = time.perf_counter()
        check_progress(progress, "detail", 0, 1)
        volumes = self.decode(coarse, use_detail=use_detail)
        if latent is None and "encoder" in self.nets:
            latent = self.encode(coarse / self.preset.coarse_scale)  # every shape gets a reusable latent
        t2 = time.perf_counter()
        out = []
        for k, s in enumerate(seeds):
            check_progress(progress, "meshing", k, len(seeds))
            tm = time.perf_counter()
            mesh = volume_to_mesh(volumes[k])
            timings = {"sampling": (t1 - t0) / len(seeds), "detail": (t2 - t1) / len(seeds),
                       "meshing": time.perf_counter() - tm}
            z = latent[k].cpu().numpy() if latent is not None else None
            out.append(GeneratedShape(mesh, s, z, coarse[k, 0].cpu().numpy(), timings))
        check_progress(progress, "meshing", len(seeds), len(seeds))
        return out

    def refine_latent(self, coarse: torch.Tensor, z0: torch.Tensor, steps: int, lr: float = 5e-2, seed: int = 0,
                      progress: ProgressFn | None = None) -> tuple[torch.Tensor, list[float]]:
        """Shape-guided refinement: Adam on z of the training loss with x₀ = C, networks frozen."""
        z = z0.detach().clone().requires_grad_(True)
        losses = self._refine([z], lambda x, t: self.eps(x, t, z), coarse, steps, lr, seed, progress)
        return z.detach(), losses

    def refine_projections(self, coarse: torch.Tensor, z0: torch.Tensor, steps: int, lr: float = 5e-2,
                           seed: int = 0, progress: ProgressFn | None = None) -> tuple[list[torch.Tensor], list[float]]:
        """The authors' later variant: refine each block's projection of z instead of z (more freedom,
        but the result is no longer a point of the latent space, so it cannot be a shape handle)."""
        with torch.no_grad():
            proj = [p.detach().clone() for p in self.nets["generator"].latent_projections(z0.to(self.device))]
        for p in proj:
            p.requires_grad_(True)
        losses = self._refine(proj, lambda x, t: self.eps(x, t, z_proj=proj), coarse, steps, lr, seed, progress)
        return [p.detach() for p in proj], losses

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
               sampler: str = "ddpm", steps: int = 100, refine_steps: int = 400,
               progress: ProgressFn | None = None) -> InversionResult:
        """Uploaded mesh → z = Enc(C) (→ refinement) → conditional sampling → mesh, with Chamfer."""
        from models.evaluation import chamfer_distance, sample_surface
        from models.mesh_io import load_normalized, normalize_mesh

        t: dict[str, float] = {}
        t0 = time.perf_counter()
        check_progress(progress, "encoding", 0, 1)
        mesh_in = (normalize_mesh(mesh_bytes) if isinstance(mesh_bytes, trimesh.Trimesh)
                   else load_normalized(mesh_bytes, file_type=file_type))
        coarse = self.coarse_of_mesh(mesh_in)
        z = self.encode(coarse)
        t["encoding"] = time.perf_counter() - t0
        losses: list[float] = []
        if refine_steps > 0:
            t0 = time.perf_counter()
            z, losses = self.refine_latent(coarse, z, refine_steps, seed=seed, progress=progress)
            t["refine"] = time.perf_counter() - t0
        shape = self.generate([seed], sampler, steps, progress=progress, latent=z)[0]
        t.update(shape.timings)
        cd = chamfer_distance(sample_surface(mesh_in, 2048, seed=0), sample_surface(shape.mesh, 2048, seed=0))
        return InversionResult(shape.mesh, z[0].cpu().numpy(), float(cd), t, losses)

    # -- ONNX -------------------------------------------------------------------------------------
    def _make_onnx_session(self):
        from models.onnx_export import detail_session

        return detail_session(self)
