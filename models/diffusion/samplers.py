"""Reverse-process samplers: respaced DDPM (the paper), DDIM (η), DPM-Solver++ 2M.

Written here rather than taken from diffusers: each is a few lines of the same ᾱ algebra, they must
draw noise per sample (batch-invariant seeds) and expose single steps for RePaint-style
harmonisation, and the worker then needs no extra dependency. ``tests/test_samplers.py`` checks
each one on the closed-form Gaussian case.

A sampler is a small object: ``timesteps`` (descending model timesteps) and ``step(i, x, eps,
gens) -> x_prev``; :func:`sample` runs the loop with a progress/cancel callback.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from wavediff.models.diffusion.schedule import Schedule, make_generators, per_sample_noise
from wavediff.models.errors import Canceled
from wavediff.models.progress import ProgressFn

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
SAMPLERS = ("ddpm", "ddim", "dpmsolver")
# Steps used when a request names a sampler but no step count (ddpm: the paper's 100 of 1000).
DEFAULT_STEPS = {"ddpm": 100, "ddim": 50, "dpmsolver": 20}
ANDERSON_BOUND = 2.0  # largest |weight| of an Anderson mix (a contraction factor of 2/3 needs 2)
LOW_NOISE_STEPS = 2  # an inversion's steps from x₀ to t = 0 and on to the next: invert_ddim's low_noise_fixed_point


def space_timesteps(T: int, steps: int) -> list[int]:
    """Evenly spaced subset of 0..T−1 including 0 (improved-diffusion respacing): 100 → 0, 10, … 990."""
    if not 1 <= steps <= T:
        raise ValueError(f"steps must be in [1, {T}], got {steps}")
    stride = T / steps
    return sorted({int(round(i * stride)) for i in range(steps)})


class Sampler:
    name = "base"
    stochastic = False
    # Optional (lo, hi) range of the data: x̂₀ is clamped to it and ε re-derived from the clamped x̂₀
    # (improved-diffusion's clip_denoised). It keeps an imperfect ε-model from leaving the data range.
    clip: tuple[float, float] | None = None

    def __init__(self, schedule: Schedule, steps: int):
        self.schedule = schedule
        self.timesteps = list(reversed(space_timesteps(schedule.T, steps)))

    def x0_eps(self, x: torch.Tensor, t: int, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x̂₀ and the ε consistent with it, after the optional clamp."""
        x0 = self.schedule.predict_x0(x, t, eps)
        if self.clip is None:
            return x0, eps
        x0 = x0.clamp(*self.clip)
        a = self.schedule.abar(t, x)
        return x0, (x - a.sqrt() * x0) / (1 - a).sqrt()

    def prev_t(self, i: int) -> int:
        return self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1

    def step(self, i: int, x: torch.Tensor, eps: torch.Tensor, gens: Sequence[torch.Generator]) -> torch.Tensor:
        raise NotImplementedError


class DDPMSampler(Sampler):
    """Ancestral sampling on the respaced chain with the fixed posterior variance β̃."""

    name = "ddpm"
    stochastic = True

    def step(self, i, x, eps, gens):
        s = self.schedule
        t, tp = self.timesteps[i], self.prev_t(i)
        a_t, a_p = s.abar(t, x), s.abar(tp, x)
        beta = 1 - a_t / a_p
        x0, _ = self.x0_eps(x, t, eps)
        mean = (a_p.sqrt() * beta / (1 - a_t)) * x0 + ((1 - beta).sqrt() * (1 - a_p) / (1 - a_t)) * x
        if tp < 0:
            return mean
        var = beta * (1 - a_p) / (1 - a_t)
        return mean + var.sqrt() * per_sample_noise(gens, x.shape[1:], x.device, x.dtype)


class DDIMSampler(Sampler):
    name = "ddim"

    def __init__(self, schedule: Schedule, steps: int, eta: float = 0.0):
        super().__init__(schedule, steps)
        self.eta = eta
        self.stochastic = eta > 0

    def step(self, i, x, eps, gens):
        s = self.schedule
        t, tp = self.timesteps[i], self.prev_t(i)
        a_t, a_p = s.abar(t, x), s.abar(tp, x)
        x0, eps = self.x0_eps(x, t, eps)
        sigma = self.eta * ((1 - a_p) / (1 - a_t) * (1 - a_t / a_p)).sqrt()
        out = a_p.sqrt() * x0 + (1 - a_p - sigma**2).clamp(min=0).sqrt() * eps
        if self.eta > 0 and tp >= 0:
            out = out + sigma * per_sample_noise(gens, x.shape[1:], x.device, x.dtype)
        return out


class DPMSolverPP2M(Sampler):
    """DPM-Solver++ (2M), data prediction, multistep, first order on the last step."""

    name = "dpmsolver"

    def __init__(self, schedule: Schedule, steps: int):
        super().__init__(schedule, steps)
        # Steps uniform in log-SNR λ (DPM-Solver's recommendation), mapped to the nearest discrete t;
        # the last model evaluation is at t = 0, so the final "jump to the data" is exact.
        lam = 0.5 * (np.log(schedule.alphas_cumprod) - np.log1p(-schedule.alphas_cumprod))
        targets = np.linspace(lam[-1], lam[0], steps) if steps > 1 else np.array([lam[-1]])
        ts = [int(np.abs(lam - v).argmin()) for v in targets]
        self.timesteps = sorted(set(ts), reverse=True)
        self._prev_x0: torch.Tensor | None = None
        self._prev_h: float | None = None

    def _lambda(self, t: int) -> float:
        a = self.schedule.alphas_cumprod[t]
        return 0.5 * float(np.log(a) - np.log1p(-a))

    def step(self, i, x, eps, gens):
        s = self.schedule
        t, tp = self.timesteps[i], self.prev_t(i)
        x0, _ = self.x0_eps(x, t, eps)
        if i == 0:
            self._prev_x0, self._prev_h = None, None
        if tp < 0:  # final step lands on the data: x = x0 (first order)
            return x0
        a_t, a_p = float(s.alphas_cumprod[t]), float(s.alphas_cumprod[tp])
        h = self._lambda(tp) - self._lambda(t)
        d = x0
        # Second order except into the last node (lower_order_final: the λ jump to t=0 is large).
        if self._prev_x0 is not None and self._prev_h is not None and i + 2 < len(self.timesteps):
            r = self._prev_h / h
            d = (1 + 1 / (2 * r)) * x0 - (1 / (2 * r)) * self._prev_x0
        self._prev_x0, self._prev_h = x0, h
        sig_ratio = np.sqrt((1 - a_p) / (1 - a_t))
        return sig_ratio * x - np.sqrt(a_p) * np.expm1(-h) * d


def make_sampler(name: str, schedule: Schedule, steps: int, eta: float = 0.0,
                 clip: tuple[float, float] | None = None) -> Sampler:
    if name == "ddpm":
        sampler: Sampler = DDPMSampler(schedule, steps)
    elif name == "ddim":
        sampler = DDIMSampler(schedule, steps, eta)
    elif name in ("dpmsolver", "dpm++2m", "dpmsolver++"):
        sampler = DPMSolverPP2M(schedule, steps)
    else:
        raise ValueError(f"unknown sampler {name!r}; choose one of {SAMPLERS}")
    sampler.clip = clip
    return sampler


def sample(eps_fn: EpsFn, shape: Sequence[int], seeds: Sequence[int], sampler: Sampler,
           device: str | torch.device = "cpu", progress: ProgressFn | None = None,
           stage: str = "sampling", x_T: torch.Tensor | None = None) -> torch.Tensor:
    """Run the reverse process for len(seeds) samples of ``shape``; x_T is drawn per sample unless given.

    ``progress(stage, step, total)`` is called after every step; returning ``False`` cancels
    (raises :class:`Canceled`), checked between steps.
    """
    gens = make_generators(seeds)
    noise = per_sample_noise(gens, shape, device)  # drawn even when x_T is given: later draws stay the same
    x = noise if x_T is None else x_T.to(device=device, dtype=noise.dtype)
    total = len(sampler.timesteps)
    for i, t in enumerate(sampler.timesteps):
        if progress is not None and progress(stage, i, total) is False:
            raise Canceled(f"canceled at step {i}/{total}")
        t_batch = torch.full((x.shape[0],), t, device=device, dtype=torch.long)
        with torch.no_grad():
            eps = eps_fn(x, t_batch)
        x = sampler.step(i, x, eps, gens)
    if progress is not None:
        progress(stage, total, total)
    return x


def anderson_mix(history: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """Anderson acceleration (type II) for the fixed point ε = G(ε), from the last evaluations ``history``
    ((G(ε), G(ε) − ε) pairs, oldest first; depth = len − 1): the affine mix of them whose residual is
    smallest, weights per sample. Depth 1 is the secant step: where G contracts by a factor λ it jumps to
    the fixed point at once instead of by λᵏ, and where it oscillates (λ < 0) it damps the oscillation.
    Deeper mixes follow a contraction that differs by direction (voxel). Each weight is bounded so that a
    near-flat difference cannot throw the iterate far."""
    values = torch.stack([v for v, _ in history], 1).flatten(2)  # (B, m + 1, N)
    residuals = torch.stack([r for _, r in history], 1).flatten(2)
    dtype = torch.float32 if values.device.type == "mps" else torch.float64  # m × m systems: exact is free
    d_value = (values[:, 1:] - values[:, :-1]).to(dtype)  # (B, m, N)
    d_residual = (residuals[:, 1:] - residuals[:, :-1]).to(dtype)
    gram = d_residual @ d_residual.transpose(1, 2)  # (B, m, m)
    rhs = d_residual @ residuals[:, -1:].to(dtype).transpose(1, 2)  # (B, m, 1)
    ridge = 1e-10 * gram.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1e-12)[:, None, None]
    weights = torch.linalg.solve(gram + ridge * torch.eye(gram.shape[-1], dtype=dtype, device=gram.device), rhs)
    weights = weights.clamp(-ANDERSON_BOUND, ANDERSON_BOUND)
    mixed = values[:, -1] - (weights.transpose(1, 2) @ d_value)[:, 0].to(values.dtype)
    return mixed.view_as(history[-1][0])


def _relative_change(residual: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
    """Each sample's last change of ε̂ as a fraction of its norm, (B,)."""
    return residual.flatten(1).norm(dim=1) / value.flatten(1).norm(dim=1).clamp_min(1e-30)


def _step_done(changes: list[torch.Tensor], tolerance: float, stall: float, stall_above: float) -> bool:
    """Whether every sample has settled (its last change of ε̂ below ``tolerance``) or stalled far from it (the
    last two iterations shrank a change still above ``stall_above`` by less than a factor ``stall``)."""
    last = changes[-1]
    done = last <= tolerance
    if stall > 0 and len(changes) > 2:
        done = done | ((last > stall * changes[-3]) & (last > stall_above))
    return bool(done.all())


def invert_ddim(eps_fn: EpsFn, x0: torch.Tensor, schedule: Schedule, steps: int,
                progress: ProgressFn | None = None, stage: str = "noise", fixed_point: int = 0,
                depth: int = 0, tolerance: float = 0.0, low_noise_fixed_point: int | None = None,
                stall: float = 0.0, stall_above: float = 0.0) -> torch.Tensor:
    """x_T whose deterministic DDIM (η = 0) reverse process returns to ``x0``: DDIM's update run upward
    on the respaced chain (Song et al. 2021 §4.3). No clamp of x̂₀: it would break the symmetry with the
    reverse process.

    Plain inversion takes ε̂ at the current step, but the reverse step from t_next uses ε̂(x_next, t_next);
    ``fixed_point`` iterations per step re-evaluate ε̂ at the point being solved for, so that the reverse
    step lands back on x (the fixed-point inversion of Pan et al. 2023, "Effective Real Image Editing with
    Accelerated Iterative Diffusion Inversion"). The last iteration's ε̂, taken at the same t a hair from
    where the step ends, starts the next step in place of a fresh call, so k iterations cost k network calls
    per step (plain inversion: 1). ``depth`` > 0 mixes each iterate with up to that many before it by
    Anderson acceleration (:func:`anderson_mix`), from the second iteration on, at no extra call.
    ``tolerance`` ends a step's iterations early once the last one changed ε̂ by less than that fraction of
    its norm, for every sample: at most steps one call settles ε̂, and the budget goes where it does not.
    ``low_noise_fixed_point`` caps the iterations of the :data:`LOW_NOISE_STEPS` lowest-noise steps instead
    of ``fixed_point``: there the iteration contracts slowest, and a shape far from the training data
    needs them settled to come back (``docs/inversion_real.md``). ``stall`` > 0 also ends a step once the
    last two iterations shrank each unsettled sample's change of ε̂, still above ``stall_above``, by less than
    that factor: a chair near the training set stalls at 1–5% in those steps and its further iterations
    change nothing that shows, while a shape far from it converges below 1% and needs every one of them. The
    service leaves it off: it also ends a converging step at a pause (``docs/inversion_real.md``)."""
    ts = space_timesteps(schedule.T, steps)
    x, cur = x0, -1
    carried: torch.Tensor | None = None
    for i, t_next in enumerate(ts):
        if progress is not None and progress(stage, i, len(ts)) is False:
            raise Canceled(f"canceled at step {i}/{len(ts)}")
        with torch.no_grad():
            # x_next is affine in ε̂ (ddim_move), so the iteration runs on ε̂ and x_next follows from it.
            eps = carried if carried is not None else eps_fn(
                x, torch.full((x.shape[0],), max(cur, 0), device=x.device, dtype=torch.long))
            history: list[tuple[torch.Tensor, torch.Tensor]] = []
            changes: list[torch.Tensor] = []
            low_noise = low_noise_fixed_point is not None and i < LOW_NOISE_STEPS
            iterations = low_noise_fixed_point if low_noise else fixed_point
            for _ in range(iterations):
                value = eps_fn(schedule.ddim_move(x, cur, t_next, eps),
                               torch.full((x.shape[0],), t_next, device=x.device, dtype=torch.long))
                residual = value - eps
                history = [*history, (value, residual)][-(depth + 1):]
                eps = anderson_mix(history) if depth and len(history) > 1 else value
                if tolerance > 0 or stall > 0:
                    changes.append(_relative_change(residual, value))
                    if _step_done(changes, tolerance, stall, stall_above):
                        break
            x_next = schedule.ddim_move(x, cur, t_next, eps)
        carried = eps if iterations else None
        x, cur = x_next, t_next
    if progress is not None:
        progress(stage, len(ts), len(ts))
    return x
