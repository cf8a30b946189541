"""Latent interpolation and region-aware manipulation (paper §3.5), on top of :class:`Pipeline`.

Part replacement, part-wise interpolation and part-wise re-generation all run two reverse processes side
by side as one batch through the generator: the *main* one (conditioned on A's latent) and a *donor*
(conditioned on B's latent, on an interpolated latent, or unconditional). Every ``delta_t`` sampler steps
the donor's coarse coefficients replace the main ones inside the region mask, then the result is
*harmonised* RePaint-style: re-noise one step with q(x_t | x_{t'}), denoise one step with both
processes, recombine — ``harmonize`` times. Two ablations: ``mode='direct'`` (sample A and B apart and
swap coefficients once at the end) and ``mode='no_harmonize'`` (combine every ΔT, never re-noise).

Only the ancestral samplers (ddpm, ddim) support the re-noising; DPM-Solver's multistep history does not.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from models.diffusion import make_generators, per_sample_noise
from models.errors import InvalidRequest
from models.pipeline import GeneratedShape, Pipeline, ProgressFn, check_progress
from models.regions import Box, region_mask
from models.samplers import make_sampler

MODES = ("full", "no_harmonize", "direct")
MIX_SAMPLERS = ("ddpm", "ddim")


def lerp(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    return (1 - alpha) * a + alpha * b


def slerp(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical interpolation (norms interpolated linearly), linear when a ∥ b."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    cos = float(np.clip(np.dot(a, b) / max(na * nb, 1e-12), -1, 1))
    omega = np.arccos(cos)
    if omega < 1e-4:
        return lerp(a, b, alpha)
    direction = (np.sin((1 - alpha) * omega) * a / na + np.sin(alpha * omega) * b / nb) / np.sin(omega)
    return direction * ((1 - alpha) * na + alpha * nb)


def _latents(pipe: Pipeline, zs: Sequence[np.ndarray | None]) -> tuple[torch.Tensor, torch.Tensor]:
    """Stack latents; ``None`` rows become unconditional through a zero latent mask."""
    dim = pipe.preset.generator.latent_dim
    z = torch.zeros(len(zs), dim, device=pipe.device)
    mask = torch.zeros(len(zs), device=pipe.device)
    for k, v in enumerate(zs):
        if v is not None:
            z[k] = torch.as_tensor(np.asarray(v), dtype=torch.float32, device=pipe.device)
            mask[k] = 1.0
    return z, mask


def mixed_sample(pipe: Pipeline, main_seeds: Sequence[int], donor_seeds: Sequence[int],
                 main_latents: Sequence[np.ndarray | None], donor_latents: Sequence[np.ndarray | None],
                 mask: np.ndarray, sampler: str = "ddpm", steps: int = 100, delta_t: int = 10,
                 harmonize: int = 10, mode: str = "full", progress: ProgressFn | None = None) -> torch.Tensor:
    """Main processes' final coarse volumes (n,1,C,C,C), region taken from the paired donors."""
    if mode not in MODES:
        raise InvalidRequest(f"mode must be one of {MODES}")
    if sampler not in MIX_SAMPLERS:
        raise InvalidRequest(f"region-aware manipulation needs an ancestral sampler {MIX_SAMPLERS}, not {sampler}")
    n = len(main_seeds)
    s = make_sampler(sampler, pipe.schedule, steps, eta=1.0, clip=pipe.coarse_range)
    gens = make_generators([*main_seeds, *donor_seeds], pipe.device)
    c = pipe.preset.coarse_size
    x = per_sample_noise(gens, (1, c, c, c), pipe.device)
    z, z_mask = _latents(pipe, [*main_latents, *donor_latents])
    m = torch.as_tensor(mask, device=pipe.device)[None, None]
    def denoise(i: int, x: torch.Tensor) -> torch.Tensor:
        t = torch.full((x.shape[0],), s.timesteps[i], device=pipe.device, dtype=torch.long)
        with torch.no_grad():
            return s.step(i, x, pipe.eps(x, t, z, z_mask), gens)

    def combine(x: torch.Tensor) -> torch.Tensor:
        main, donor = x[:n], x[n:]
        return torch.cat([m * donor + (1 - m) * main, donor])

    total = len(s.timesteps)
    for i, t in enumerate(s.timesteps):
        check_progress(progress, "sampling", i, total)
        x = denoise(i, x)
        tp = s.prev_t(i)
        if mode != "direct" and tp >= 0 and (i + 1) % delta_t == 0:
            x = combine(x)
            for _ in range(harmonize if mode == "full" else 0):
                x = pipe.schedule.q_step(x, tp, t, per_sample_noise(gens, x.shape[1:], pipe.device))
                x = combine(denoise(i, x))
    check_progress(progress, "sampling", total, total)
    if mode == "direct":
        x = combine(x)
    return x[:n]


def _shapes(pipe: Pipeline, coarse: torch.Tensor, seeds: Sequence[int], latents: Sequence[np.ndarray | None],
            progress: ProgressFn | None) -> list[GeneratedShape]:
    from models.meshing import volume_to_mesh

    check_progress(progress, "detail", 0, 1)
    volumes = pipe.decode(coarse)
    out = []
    for k, seed in enumerate(seeds):
        check_progress(progress, "meshing", k, len(seeds))
        out.append(GeneratedShape(volume_to_mesh(volumes[k]), int(seed), latents[k], coarse[k, 0].cpu().numpy()))
    return out


def latent_of_seed(pipe: Pipeline, seed: int, sampler: str = "ddpm", steps: int = 100,
                   progress: ProgressFn | None = None) -> np.ndarray:
    """A generated sample as a source: sample its coarse volume unconditionally, then encode it."""
    coarse = pipe.sample_coarse([seed], sampler, steps, progress=progress)
    return pipe.encode(coarse / pipe.preset.coarse_scale)[0].cpu().numpy()


def interpolate(pipe: Pipeline, z_a: np.ndarray, z_b: np.ndarray, alphas: Sequence[float], seed: int = 0,
                sampler: str = "ddpm", steps: int = 100, method: str = "linear",
                progress: ProgressFn | None = None) -> list[GeneratedShape]:
    """One shape per α; the same noise seed for every α, so only the latent moves."""
    fn = {"linear": lerp, "slerp": slerp}.get(method)
    if fn is None:
        raise InvalidRequest("method must be 'linear' or 'slerp'")
    zs = [fn(np.asarray(z_a), np.asarray(z_b), float(a)) for a in alphas]
    z, _ = _latents(pipe, zs)
    coarse = pipe.sample_coarse([seed] * len(zs), sampler, steps, eta=1.0, latent=z, progress=progress)
    return _shapes(pipe, coarse, [seed] * len(zs), zs, progress)


def part_replace(pipe: Pipeline, z_a: np.ndarray, z_b: np.ndarray, boxes: Sequence[Box], seed: int = 0,
                 donor_seed: int | None = None, margin: float = 0.0, mode: str = "full", sampler: str = "ddpm",
                 steps: int = 100, delta_t: int = 10, harmonize: int = 10,
                 progress: ProgressFn | None = None) -> GeneratedShape:
    """A with region R taken from B."""
    p = pipe.preset
    mask = region_mask(boxes, p.coarse_size, p.resolution, p.levels, margin)
    coarse = mixed_sample(pipe, [seed], [seed if donor_seed is None else donor_seed], [z_a], [z_b], mask,
                          sampler, steps, delta_t, harmonize, mode, progress)
    return _shapes(pipe, coarse, [seed], [z_a], progress)[0]


def part_interpolate(pipe: Pipeline, z_a: np.ndarray, z_b: np.ndarray, boxes: Sequence[Box],
                     alphas: Sequence[float], seed: int = 0, margin: float = 0.0, mode: str = "full",
                     sampler: str = "ddpm", steps: int = 100, delta_t: int = 10, harmonize: int = 10,
                     method: str = "linear", progress: ProgressFn | None = None) -> list[GeneratedShape]:
    """Only R moves from A toward B: the donor of each α is conditioned on the interpolated latent."""
    fn = {"linear": lerp, "slerp": slerp}.get(method)
    if fn is None:
        raise InvalidRequest("method must be 'linear' or 'slerp'")
    p = pipe.preset
    mask = region_mask(boxes, p.coarse_size, p.resolution, p.levels, margin)
    donors = [fn(np.asarray(z_a), np.asarray(z_b), float(a)) for a in alphas]
    k = len(donors)
    coarse = mixed_sample(pipe, [seed] * k, [seed] * k, [z_a] * k, donors, mask, sampler, steps, delta_t,
                          harmonize, mode, progress)
    return _shapes(pipe, coarse, [seed] * k, [z_a] * k, progress)


def part_regenerate(pipe: Pipeline, z_a: np.ndarray, boxes: Sequence[Box], n: int, seed: int = 0,
                    source_seed: int = 0, margin: float = 0.0, mode: str = "full", sampler: str = "ddpm",
                    steps: int = 100, delta_t: int = 10, harmonize: int = 10,
                    progress: ProgressFn | None = None) -> list[GeneratedShape]:
    """n variants of A with R re-generated by unconditional processes of seeds seed..seed+n−1."""
    p = pipe.preset
    mask = region_mask(boxes, p.coarse_size, p.resolution, p.levels, margin)
    seeds = [seed + k for k in range(n)]
    coarse = mixed_sample(pipe, [source_seed] * n, seeds, [z_a] * n, [None] * n, mask, sampler, steps, delta_t,
                          harmonize, mode, progress)
    return _shapes(pipe, coarse, seeds, [z_a] * n, progress)
