"""Inversion: a mesh → its shape code (z = Enc(C), then shape-guided refinement, then its x_T by DDIM
inversion) → conditional sampling → a mesh, with the Chamfer distance to the input.

Functions on a :class:`Pipeline` (networks frozen): refinement minimises the training loss of
:func:`wavediff.models.diffusion.schedule.training_loss` with x₀ = C.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from wavediff.models.diffusion.schedule import training_loss
from wavediff.models.errors import InvalidRequest
from wavediff.models.evaluation import chamfer_distance, sample_surface
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.inference.pipeline import Pipeline, check_noise_mode
from wavediff.models.progress import ProgressFn, check_progress
from wavediff.models.representation.mesh_io import load_normalized, normalize_mesh
from wavediff.models.representation.meshing import volume_to_mesh
from wavediff.models.representation.upload import SURFACE_POINTS, MeshVolume

REFINE_TARGETS = ("projections", "latent")


@dataclass
class InversionResult:
    mesh: trimesh.Trimesh
    code: ShapeCode
    chamfer: float
    timings: dict[str, float] = field(default_factory=dict)
    refine_losses: list[float] = field(default_factory=list)
    coarse: np.ndarray | None = None  # the sampled coarse volume (scaled) the mesh was decoded from


def refine_latent(pipe: Pipeline, coarse: torch.Tensor, z0: torch.Tensor, steps: int, lr: float = 5e-2,
                  seed: int = 0, progress: ProgressFn | None = None) -> tuple[ShapeCode, list[float]]:
    """Shape-guided refinement (the paper): Adam on z of the training loss with x₀ = C, networks frozen."""
    z = z0.detach().clone().to(pipe.device).requires_grad_(True)
    losses = _refine(pipe, [z], lambda x, t: pipe.eps(x, t, z), coarse, steps, lr, seed, progress)
    return ShapeCode(z.detach()[0].cpu().numpy()), losses


def refine_projections(pipe: Pipeline, coarse: torch.Tensor, z0: torch.Tensor, steps: int, lr: float = 5e-2,
                       seed: int = 0, progress: ProgressFn | None = None) -> tuple[ShapeCode, list[float]]:
    """The authors' later variant, and the default: z stays the encoder's, and Adam refines an offset
    to every block's projection of z (more freedom than z alone; see :mod:`.codes`). z stays on the device
    until the code is made (what :meth:`Pipeline.conditioning` of its ShapeCode would give)."""
    offset = torch.zeros(1, sum(pipe.offset_sizes), device=pipe.device, requires_grad=True)
    with torch.no_grad():
        proj0 = pipe.nets["generator"].latent_projections(z0.detach()[:1].to(pipe.device, torch.float32))

    def eps(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        parts = offset.split(pipe.offset_sizes, dim=1)
        return pipe.eps(x, t, z_proj=[p + o for p, o in zip(proj0, parts, strict=True)])

    losses = _refine(pipe, [offset], eps, coarse, steps, lr, seed, progress)
    return ShapeCode(z0.detach()[0].float().cpu().numpy(), offset.detach()[0].cpu().numpy()), losses


def code_of_mesh(pipe: Pipeline, mesh: trimesh.Trimesh | MeshVolume, refine_steps: int = 400,
                 refine_target: str = "projections", seed: int = 0, progress: ProgressFn | None = None,
                 with_noise: bool = True, sampling_steps: int | None = None,
                 fixed_point: int | None = None) -> tuple[ShapeCode, list[float], dict]:
    """A normalised mesh's (or an upload's :class:`MeshVolume`'s) code: its coarse volume C, then
    :func:`code_of_coarse`; also the refinement losses and the seconds of each phase."""
    t0 = time.perf_counter()
    check_progress(progress, "encoding", 0, 1)
    coarse = pipe.coarse_of_tsdf(mesh.tsdf) if isinstance(mesh, MeshVolume) else pipe.coarse_of_mesh(mesh)
    spent = time.perf_counter() - t0
    code, losses, timings = code_of_coarse(pipe, coarse, refine_steps, refine_target, seed, progress, with_noise,
                                           sampling_steps, fixed_point)
    timings["encoding"] += spent
    return code, losses, timings


def code_of_coarse(pipe: Pipeline, coarse: torch.Tensor, refine_steps: int = 400, refine_target: str = "projections",
                   seed: int = 0, progress: ProgressFn | None = None, with_noise: bool = True,
                   sampling_steps: int | None = None,
                   fixed_point: int | None = None) -> tuple[ShapeCode, list[float], dict]:
    """The code of an unscaled coarse volume (1,1,C,C,C): z = Enc(C), then ``refine_steps`` of shape-guided
    refinement of ``refine_target``, then (``with_noise``) its x_T by DDIM inversion under that code, in
    :meth:`Pipeline.noise_steps` of ``sampling_steps``, with ``fixed_point`` iterations per step
    (:func:`~wavediff.models.diffusion.samplers.invert_ddim`; None: the pipeline's default)."""
    if refine_target not in REFINE_TARGETS:
        raise InvalidRequest(f"refine_target must be one of {REFINE_TARGETS}")
    t0 = time.perf_counter()
    z = pipe.encode(coarse)
    timings = {"encoding": time.perf_counter() - t0}
    if refine_steps > 0:
        t0 = time.perf_counter()
        refine = refine_projections if refine_target == "projections" else refine_latent
        code, losses = refine(pipe, coarse, z, refine_steps, seed=seed, progress=progress)
        timings["refine"] = time.perf_counter() - t0
    else:
        code, losses = ShapeCode(z[0].cpu().numpy()), []
    if with_noise:
        t0 = time.perf_counter()
        noisy = pipe.invert_noise(coarse * pipe.preset.coarse_scale, [code], progress, sampling_steps, fixed_point)[0]
        assert noisy is not None  # a code in gives a code out
        code = noisy
        timings["noise"] = time.perf_counter() - t0
    return code, losses, timings


def _refine(pipe: Pipeline, params: list[torch.Tensor], eps: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
            coarse: torch.Tensor, steps: int, lr: float, seed: int, progress: ProgressFn | None) -> list[float]:
    g = torch.Generator(device="cpu")  # a seed names the same draws on every device
    g.manual_seed(seed)
    opt = torch.optim.Adam(params, lr=lr)
    x0 = coarse.to(pipe.device) * pipe.preset.coarse_scale
    gen = pipe.nets["generator"]
    gen.requires_grad_(False)
    losses: list[torch.Tensor] = []  # read back once at the end: a read per step would sync a GPU each step
    try:
        for i in range(steps):
            check_progress(progress, "refine", i, steps)
            loss = training_loss(eps, x0, pipe.schedule, generator=g)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.detach())
    finally:
        gen.requires_grad_(True)
    return torch.stack(losses).tolist() if losses else []


def invert(pipe: Pipeline, mesh: bytes | trimesh.Trimesh | MeshVolume, file_type: str | None = None, seed: int = 0,
           sampler: str = "ddim", steps: int = 100, refine_steps: int = 400, refine_target: str = "projections",
           progress: ProgressFn | None = None, noise: str = "inverted",
           fixed_point: int | None = None, join_if_closer: bool = True,
           mesh_upsample: int | None = None) -> InversionResult:
    """Uploaded mesh → code (:func:`code_of_mesh`) → conditional sampling → mesh, with Chamfer.

    ``noise='inverted'`` samples by deterministic DDIM from the shape's own x_T (``sampler`` must
    then be ddim), without clamping x̂₀ as the inversion does not: the output is the input as the model
    can represent it. ``'seed'`` is the paper's conditional sampling from the seed's noise, where only the
    code carries the shape. ``fixed_point``: iterations per inversion step (None: the pipeline's default).
    ``join_if_closer``: a surface the pipeline joined (``join_gaps``) is kept only where it is closer to the
    input than the zero level set (:func:`closer_surface`). ``mesh_upsample``: the surface from the field's cubic
    spline at that many times the grid (None: the model's ``invert_mesh_upsample``; 1: the grid's own).

    A :class:`MeshVolume` (an upload already converted, e.g. in the worker's sandbox) skips parsing."""
    check_noise_mode(noise, sampler)
    if isinstance(mesh, MeshVolume):
        mesh_in: trimesh.Trimesh | MeshVolume = mesh
        surface = mesh.surface
    else:
        mesh_in = (normalize_mesh(mesh) if isinstance(mesh, trimesh.Trimesh)
                   else load_normalized(mesh, file_type=file_type))
        surface = sample_surface(mesh_in, SURFACE_POINTS, seed=0)
    code, losses, t = code_of_mesh(pipe, mesh_in, refine_steps, refine_target, seed, progress,
                                   sampling_steps=steps, fixed_point=fixed_point)
    upsample = pipe.preset.invert_mesh_upsample if mesh_upsample is None else mesh_upsample
    with pipe.smoothing(upsample):
        shape = pipe.generate([seed], sampler, steps, progress=progress, codes=[code],
                              use_noise=noise == "inverted", clamp=noise != "inverted",
                              keep_volume=join_if_closer and pipe.join_gaps > 0)[0]
    t.update(shape.timings)
    cd = chamfer_distance(surface, sample_surface(shape.mesh, SURFACE_POINTS, seed=0))
    mesh = shape.mesh
    if shape.volume is not None and mesh.metadata.get("iso_level", 0.0) > 0:  # kept only to join if closer
        t0 = time.perf_counter()
        mesh, cd = closer_surface(shape.volume, mesh, float(cd), surface, upsample)
        t["meshing"] = t.get("meshing", 0.0) + time.perf_counter() - t0
    return InversionResult(mesh, code, float(cd), t, losses, shape.coarse)


def closer_surface(volume: np.ndarray, joined: trimesh.Trimesh, joined_cd: float,
                   surface: np.ndarray, upsample: int = 1) -> tuple[trimesh.Trimesh, float]:
    """A surface joined from ``volume`` (Chamfer ``joined_cd`` to the input's ``surface`` points) or the
    volume's zero level set, whichever is closer to the input, with its Chamfer distance.

    Joining thickens a shape that fell into pieces, which serves a sample that should be whole; an input
    in pieces (armchairs whose cushions are separate bodies) comes back in pieces when inverted faithfully,
    and joining it cost CD×10³ 9.2 → 19.5 on one such chair (``benchmarks/bench_invert_real.py``)."""
    plain = volume_to_mesh(volume, upsample=upsample)
    plain_cd = float(chamfer_distance(surface, sample_surface(plain, SURFACE_POINTS, seed=0)))
    return (plain, plain_cd) if plain_cd < joined_cd else (joined, joined_cd)
