"""Latent interpolation and region-aware manipulation (paper §3.5), on top of :class:`Pipeline`.

Part replacement, part-wise interpolation and part-wise re-generation all run two reverse processes side
by side as one batch through the generator: the *main* one (conditioned on A's code) and a *donor*
(conditioned on B's code, on an interpolated code, or unconditional). Every ``delta_t`` sampler steps
the donor's coarse coefficients replace the main ones inside the region mask, then the result is
*harmonised* RePaint-style: re-noise one step with q(x_t | x_{t'}), denoise one step, recombine —
``harmonize`` times. Two ablations: ``mode='direct'`` (sample A and B apart and swap coefficients once
at the end) and ``mode='no_harmonize'`` (combine every ΔT, never re-noise).

The donor is RePaint's known region, so harmonisation re-noises and re-denoises only the main
processes and recombines them with the donor's state as it was; the donor itself runs its plain
reverse process. Re-sampling the donor too (each of the 10 ΔT intervals then re-samples it 10 times,
with nothing to hold it) let it drift to the model's mean shape: with the bundled model, the donor's
legs went from CD 5.1e-3 to 437e-3 against B (``benchmarks/bench_manipulation.py``). Anchored, the
donor is unchanged and the harmonisation costs half the network passes.

Only the ancestral samplers (ddpm, ddim) support the re-noising; DPM-Solver's multistep history does not.

With ``use_noise`` (the API's ``noise='inverted'``) every process whose code holds an x_T starts from it
and the reverse steps are deterministic DDIM (η = 0), so A and B come back as they were; harmonisation
then backs up by DDIM's deterministic inverse step instead of fresh noise. Fresh noise erased what A's
x_T carries: A's untouched region drifted from CD 1.2×10⁻³ (direct swap) to 9.5×10⁻³, against 1.8×10⁻³
with the inverse step (4 pairs, ``benchmarks/bench_manipulation.py``). Without ``use_noise`` (the
paper's setting) all processes start from their seeds' noise and take ancestral steps (η = 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from wavediff.models.diffusion.schedule import make_generators, per_sample_noise
from wavediff.models.errors import InvalidRequest
from wavediff.models.inference.codes import METHODS, ShapeCode
from wavediff.models.inference.codes import interpolate as interpolate_codes
from wavediff.models.inference.pipeline import (
    GeneratedShape,
    Pipeline,
    check_noise_mode,
    code_noise,
)
from wavediff.models.progress import ProgressFn, check_progress
from wavediff.models.representation.regions import Box, region_mask

MODES = ("full", "no_harmonize", "direct")
MIX_SAMPLERS = ("ddpm", "ddim")


def _path(a: ShapeCode, b: ShapeCode, alphas: Sequence[float], method: str) -> list[ShapeCode]:
    if method not in METHODS:
        raise InvalidRequest(f"method must be one of {METHODS}")
    return [interpolate_codes(a, b, float(alpha), method) for alpha in alphas]


def mixed_sample(pipe: Pipeline, main_seeds: Sequence[int], donor_seeds: Sequence[int],
                 main_codes: Sequence[ShapeCode | None], donor_codes: Sequence[ShapeCode | None],
                 mask: np.ndarray, sampler: str = "ddpm", steps: int = 100, delta_t: int = 10,
                 harmonize: int = 10, mode: str = "full", progress: ProgressFn | None = None,
                 with_donors: bool = False, use_noise: bool = False) -> torch.Tensor:
    """Main processes' final coarse volumes (n,1,C,C,C), region taken from the paired donors (a ``None``
    code is an unconditional process); ``with_donors`` appends the donors' own final volumes."""
    if mode not in MODES:
        raise InvalidRequest(f"mode must be one of {MODES}")
    if sampler not in MIX_SAMPLERS:
        raise InvalidRequest(f"region-aware manipulation needs an ancestral sampler {MIX_SAMPLERS}, not {sampler}")
    check_noise_mode("inverted" if use_noise else "seed", sampler)
    n = len(main_seeds)
    s = pipe.make_sampler(sampler, steps, eta=0.0 if use_noise else 1.0)
    gens = make_generators([*main_seeds, *donor_seeds])
    c = pipe.preset.coarse_size
    x = per_sample_noise(gens, (1, c, c, c), pipe.device)
    if use_noise:
        x = code_noise(x, [*main_codes, *donor_codes])
    proj, z_mask = pipe.conditioning([*main_codes, *donor_codes])
    m = torch.as_tensor(mask, device=pipe.device)[None, None]
    everyone, mains = slice(None), slice(0, n)

    def eps_at(x: torch.Tensor, t: int, rows: slice) -> torch.Tensor:
        t_batch = torch.full((x.shape[0],), t, device=pipe.device, dtype=torch.long)
        with torch.no_grad():
            return pipe.eps(x, t_batch, z_mask=z_mask[rows], z_proj=[p[rows] for p in proj])

    def denoise(i: int, x: torch.Tensor, rows: slice) -> torch.Tensor:
        return s.step(i, x, eps_at(x, s.timesteps[i], rows), gens[rows])

    def renoise(x: torch.Tensor, t_from: int, t_to: int) -> torch.Tensor:
        """Back up one step: q(x_t | x_t') with fresh noise, or (``use_noise``) DDIM's deterministic
        inverse step, which keeps the main process on the path its own x_T set."""
        if not use_noise:
            return pipe.schedule.q_step(x, t_from, t_to, per_sample_noise(gens[:n], x.shape[1:], pipe.device))
        return pipe.schedule.ddim_move(x, t_from, t_to, eps_at(x, t_from, mains))

    total = len(s.timesteps)
    for i, t in enumerate(s.timesteps):
        check_progress(progress, "sampling", i, total)
        x = denoise(i, x, everyone)
        tp = s.prev_t(i)
        if mode != "direct" and tp >= 0 and (i + 1) % delta_t == 0:
            main, donor = x[:n], x[n:]
            main = m * donor + (1 - m) * main
            for _ in range(harmonize if mode == "full" else 0):
                main = m * donor + (1 - m) * denoise(i, renoise(main, tp, t), mains)
            x = torch.cat([main, donor])
    check_progress(progress, "sampling", total, total)
    main, donor = x[:n], x[n:]
    if mode == "direct":
        main = m * donor + (1 - m) * main
    return torch.cat([main, donor]) if with_donors else main


def _shapes(pipe: Pipeline, coarse: torch.Tensor, seeds: Sequence[int], codes: Sequence[ShapeCode | None],
            progress: ProgressFn | None) -> list[GeneratedShape]:
    check_progress(progress, "detail", 0, 1)
    volumes = pipe.decode(coarse)
    out = []
    for k, seed in enumerate(seeds):
        check_progress(progress, "meshing", k, len(seeds))
        out.append(GeneratedShape(pipe.mesh(volumes[k]), int(seed), codes[k], coarse[k, 0].cpu().numpy()))
    return out


def code_of_seed(pipe: Pipeline, seed: int, sampler: str = "ddpm", steps: int = 100,
                 progress: ProgressFn | None = None, use_noise: bool = False) -> ShapeCode:
    """A generated sample as a source: sample its coarse volume unconditionally, then encode it; with
    ``use_noise`` it is sampled deterministically and keeps the seed's noise as its x_T."""
    check_noise_mode("inverted" if use_noise else "seed", sampler)
    coarse = pipe.sample_coarse([seed], sampler, steps, progress=progress)
    code = pipe.codes_of_coarse(coarse)[0]
    return code.with_noise(pipe.start_noise([seed])[0].cpu().numpy()) if use_noise else code


def interpolate(pipe: Pipeline, z_a: ShapeCode, z_b: ShapeCode, alphas: Sequence[float], seed: int = 0,
                sampler: str = "ddpm", steps: int = 100, method: str = "linear",
                progress: ProgressFn | None = None, use_noise: bool = False) -> list[GeneratedShape]:
    """One shape per α. With ``use_noise`` and x_T in both codes, x_T is slerped along with the code and
    sampled by deterministic DDIM; otherwise every α starts from the same seed's noise and only the code
    moves (the paper's setting)."""
    check_noise_mode("inverted" if use_noise else "seed", sampler)
    path = _path(z_a, z_b, alphas, method)
    coarse = pipe.sample_coarse([seed] * len(path), sampler, steps, eta=0.0 if use_noise else 1.0, codes=path,
                                progress=progress, use_noise=use_noise)
    return _shapes(pipe, coarse, [seed] * len(path), path, progress)


def part_replace(pipe: Pipeline, z_a: ShapeCode, z_b: ShapeCode, boxes: Sequence[Box], seed: int = 0,
                 donor_seed: int | None = None, margin: float = 0.0, mode: str = "full", sampler: str = "ddpm",
                 steps: int = 100, delta_t: int = 10, harmonize: int = 10,
                 progress: ProgressFn | None = None, use_noise: bool = False) -> GeneratedShape:
    """A with region R taken from B."""
    p = pipe.preset
    mask = region_mask(boxes, p.coarse_size, p.resolution, p.levels, margin)
    coarse = mixed_sample(pipe, [seed], [seed if donor_seed is None else donor_seed], [z_a], [z_b], mask,
                          sampler, steps, delta_t, harmonize, mode, progress, use_noise=use_noise)
    return _shapes(pipe, coarse, [seed], [z_a], progress)[0]


def part_interpolate(pipe: Pipeline, z_a: ShapeCode, z_b: ShapeCode, boxes: Sequence[Box],
                     alphas: Sequence[float], seed: int = 0, margin: float = 0.0, mode: str = "full",
                     sampler: str = "ddpm", steps: int = 100, delta_t: int = 10, harmonize: int = 10,
                     method: str = "linear", progress: ProgressFn | None = None,
                     use_noise: bool = False) -> list[GeneratedShape]:
    """Only R moves from A toward B: the donor of each α is conditioned on the interpolated code (and
    starts from the slerped x_T with ``use_noise``)."""
    donors = _path(z_a, z_b, alphas, method)
    p = pipe.preset
    mask = region_mask(boxes, p.coarse_size, p.resolution, p.levels, margin)
    k = len(donors)
    coarse = mixed_sample(pipe, [seed] * k, [seed] * k, [z_a] * k, donors, mask, sampler, steps, delta_t,
                          harmonize, mode, progress, use_noise=use_noise)
    return _shapes(pipe, coarse, [seed] * k, [z_a] * k, progress)


def part_regenerate(pipe: Pipeline, z_a: ShapeCode, boxes: Sequence[Box], n: int, seed: int = 0,
                    source_seed: int = 0, margin: float = 0.0, mode: str = "full", sampler: str = "ddpm",
                    steps: int = 100, delta_t: int = 10, harmonize: int = 10,
                    progress: ProgressFn | None = None, use_noise: bool = False) -> list[GeneratedShape]:
    """n variants of A with R re-generated by unconditional processes of seeds seed..seed+n−1 (they
    start from those seeds' noise in both noise modes: the region must vary)."""
    p = pipe.preset
    mask = region_mask(boxes, p.coarse_size, p.resolution, p.levels, margin)
    seeds = [seed + k for k in range(n)]
    coarse = mixed_sample(pipe, [source_seed] * n, seeds, [z_a] * n, [None] * n, mask, sampler, steps, delta_t,
                          harmonize, mode, progress, use_noise=use_noise)
    return _shapes(pipe, coarse, seeds, [z_a] * n, progress)
