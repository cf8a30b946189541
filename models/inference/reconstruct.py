"""Reconstruction (paper §5.4): a point cloud or one image → Ĉ by its input kind's encoder → the shape's
code, as an uploaded mesh gets it (z = Enc(Ĉ), x_T by DDIM inversion) → conditional sampling → a mesh.

``noise='none'`` (the default) decodes Ĉ directly (detail predictor, inverse pyramid): the most faithful
route measured (``docs/reconstruction.md``). ``noise='inverted'`` samples back by deterministic DDIM from
Ĉ's own x_T, as invert does. ``noise='seed'`` is the paper's route: only z = Enc(Ĉ) carries the shape and
sampling starts from the seed's noise; with the bundled models' weakly steering codes that lands near
some chair rather than this one. With 'none' and 'inverted' the code keeps Ĉ's x_T (DDIM inversion), so
the result is a handle that manipulation jobs start from, like an inverted shape's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from wavediff.models.errors import InvalidInput, InvalidRequest
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.inference.inversion import code_of_coarse
from wavediff.models.inference.pipeline import Pipeline, check_noise_mode
from wavediff.models.progress import ProgressFn, check_progress
from wavediff.models.representation.inputs import normalize_cloud, prepare_image


@dataclass
class ReconstructionResult:
    mesh: trimesh.Trimesh
    code: ShapeCode
    coarse: np.ndarray  # Ĉ, unscaled (C, C, C)
    timings: dict[str, float] = field(default_factory=dict)


def encoder_input(kind: str, data: np.ndarray) -> torch.Tensor:
    """A batch of one: (1, N, 3) normalised points, or the (1, 2, 64, 64) prepared image."""
    if kind == "points":
        return torch.from_numpy(normalize_cloud(data))[None]
    if kind == "image":
        return torch.from_numpy(prepare_image(data))[None]
    raise InvalidRequest(f"unknown reconstruction input kind {kind!r}")


@torch.no_grad()
def predict_coarse(pipe: Pipeline, kind: str, data: np.ndarray) -> torch.Tensor:
    """Ĉ (1, 1, C, C, C), unscaled, from a point cloud (N, 3) or an image (H, W[, 3|4]) uint8."""
    if kind not in pipe.recon:
        have = ", ".join(sorted(pipe.recon)) or "none"
        raise InvalidRequest(f"model {pipe.name!r} has no {kind} encoder, so it cannot reconstruct from "
                             f"{'a point cloud' if kind == 'points' else 'an image'} (it has: {have})")
    try:
        x = encoder_input(kind, data)
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc
    return pipe.recon[kind](x.to(pipe.device)).float() / pipe.preset.coarse_scale


def reconstruct(pipe: Pipeline, kind: str, data: np.ndarray, seed: int = 0, sampler: str = "ddim", steps: int = 50,
                noise: str = "none", progress: ProgressFn | None = None) -> ReconstructionResult:
    """Points or an image → mesh and code (see the module docstring)."""
    if noise != "none":
        check_noise_mode(noise, sampler)
    elif sampler != "ddim":
        raise InvalidRequest(f"noise='none' keeps x_T for the deterministic sampler 'ddim', not {sampler!r}")
    check_progress(progress, "encoding", 0, 1)
    t0 = time.perf_counter()
    coarse = predict_coarse(pipe, kind, data)
    spent = time.perf_counter() - t0
    code, _, timings = code_of_coarse(pipe, coarse, refine_steps=0, progress=progress,
                                      with_noise=noise != "seed", sampling_steps=steps)
    timings["encoding"] += spent
    if noise == "none":
        t0 = time.perf_counter()
        check_progress(progress, "detail", 0, 1)
        volume = pipe.decode(coarse * pipe.preset.coarse_scale)[0]
        t1 = time.perf_counter()
        check_progress(progress, "meshing", 0, 1)
        mesh = pipe.mesh(volume)
        timings.update(detail=t1 - t0, meshing=time.perf_counter() - t1)
    else:
        shape = pipe.generate([seed], sampler, steps, progress=progress, codes=[code],
                              use_noise=noise == "inverted", clamp=noise != "inverted")[0]
        mesh = shape.mesh
        timings.update(shape.timings)
    return ReconstructionResult(mesh, code, coarse[0, 0].cpu().numpy(), timings)
