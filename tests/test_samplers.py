"""Samplers against the closed-form case: with the exact ε of a Gaussian data set they must
recover that distribution; and per-sample seeds must not depend on batch composition."""

from __future__ import annotations

import pytest
import torch

from wavediff.models.diffusion.samplers import (
    ANDERSON_BOUND,
    anderson_mix,
    invert_ddim,
    make_sampler,
    sample,
    space_timesteps,
)
from wavediff.models.diffusion.schedule import Schedule
from wavediff.models.errors import Canceled

MU, SD = 0.7, 0.4


def exact_eps(schedule: Schedule):
    """E[ε | x_t] for data x₀ ~ N(MU, SD²) iid per voxel."""

    def eps(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        a = schedule.abar(t, x)
        return (1 - a).sqrt() * (x - a.sqrt() * MU) / (a * SD**2 + 1 - a)

    return eps


@pytest.mark.parametrize(
    "name,steps,eta,tol",
    [("ddpm", 100, 0.0, 0.03), ("ddpm", 20, 0.0, 0.05), ("ddim", 50, 0.0, 0.03), ("ddim", 50, 1.0, 0.05),
     ("dpmsolver", 20, 0.0, 0.03), ("dpmsolver", 10, 0.0, 0.05)],
)
def test_sampler_recovers_gaussian(name: str, steps: int, eta: float, tol: float) -> None:
    schedule = Schedule()
    sampler = make_sampler(name, schedule, steps, eta)
    x = sample(exact_eps(schedule), (16, 16, 16), seeds=range(8), sampler=sampler)
    assert abs(x.mean().item() - MU) < tol
    assert abs(x.std().item() - SD) < tol * 2


def test_wrong_model_is_detected() -> None:
    """The check above can fail: a model that ignores the data (ε = x) lands elsewhere."""
    schedule = Schedule()
    x = sample(lambda x, t: torch.zeros_like(x), (8, 8, 8), seeds=[0, 1], sampler=make_sampler("ddim", schedule, 20))
    assert abs(x.std().item() - SD) > 0.2 or abs(x.mean().item() - MU) > 0.2


@pytest.mark.parametrize("name", ["ddpm", "ddim", "dpmsolver"])
def test_per_sample_seed_invariant_to_batch(name: str) -> None:
    schedule = Schedule()
    eps = exact_eps(schedule)
    seeds = [11, 12, 13, 14, 15, 16, 17, 18]
    batch = sample(eps, (6, 6, 6), seeds=seeds, sampler=make_sampler(name, schedule, 10, 1.0))
    alone = sample(eps, (6, 6, 6), seeds=[13], sampler=make_sampler(name, schedule, 10, 1.0))
    torch.testing.assert_close(batch[2], alone[0])
    assert not torch.allclose(batch[0], batch[1])


def test_respacing_matches_paper() -> None:
    ts = space_timesteps(1000, 100)
    assert ts[:3] == [0, 10, 20] and ts[-1] == 990 and len(ts) == 100


def test_progress_and_cancel() -> None:
    schedule = Schedule()
    seen: list[tuple[str, int, int]] = []
    sample(exact_eps(schedule), (4, 4, 4), [0], make_sampler("ddim", schedule, 5),
           progress=lambda s, i, n: seen.append((s, i, n)))
    assert seen[0] == ("sampling", 0, 5) and seen[-1] == ("sampling", 5, 5)
    with pytest.raises(Canceled):
        sample(exact_eps(schedule), (4, 4, 4), [0], make_sampler("ddim", schedule, 5),
               progress=lambda s, i, n: i < 2)


def test_clip_keeps_samples_in_range() -> None:
    """x̂₀ clamping (clip_denoised) bounds what a wrong model can produce."""
    schedule = Schedule()
    wild = lambda x, t: -3 * x  # noqa: E731 - a badly wrong ε-model
    for name in ("ddpm", "ddim", "dpmsolver"):
        s = make_sampler(name, schedule, 10, clip=(-1.0, 2.0))
        x = sample(wild, (4, 4, 4), [0, 1], s)
        assert x.min() >= -1.0 - 1e-4 and x.max() <= 2.0 + 1e-4


def test_ddim_inversion_comes_back_and_can_fail() -> None:
    """With the exact ε, deterministic DDIM from invert_ddim(x₀) returns x₀ up to the scheme's first-order
    error (halved by doubling the steps: 0.027 RMS at 100 steps for data of SD 0.4); the inverted x_T of
    N(MU, SD²) data is ~N(0, 1). The same x_T under the wrong model does not come back."""
    schedule = Schedule()
    x0 = MU + SD * torch.randn((4, 8, 8, 8), generator=torch.Generator().manual_seed(0))
    rms = {}
    for steps in (100, 200):
        x_T = invert_ddim(exact_eps(schedule), x0, schedule, steps)
        assert abs(x_T.std().item() - 1) < 0.05 and abs(x_T.mean().item()) < 0.05
        back = sample(exact_eps(schedule), (8, 8, 8), seeds=range(4), sampler=make_sampler("ddim", schedule, steps),
                      x_T=x_T)
        rms[steps] = (back - x0).pow(2).mean().sqrt().item()
    assert rms[100] < 0.1 * SD and rms[200] < 0.6 * rms[100]
    wrong = sample(lambda x, t: torch.zeros_like(x), (8, 8, 8), seeds=range(4),
                   sampler=make_sampler("ddim", schedule, 200), x_T=x_T)
    assert (wrong - x0).pow(2).mean().sqrt().item() > 1.0


def test_fixed_point_inversion_retraces_the_reverse_process() -> None:
    """Plain inversion takes ε̂ at the step it leaves; fixed-point iterations take it where the reverse step
    starts, so the round trip's error falls with each (exact ε, 50 steps: RMS 0.052, 0.0039, 0.00027), and 0
    iterations is the plain inversion exactly. A clamped reverse process breaks the round trip again, which
    is why inverted shapes are sampled without the clamp."""
    schedule = Schedule()
    x0 = MU + SD * torch.randn((4, 8, 8, 8), generator=torch.Generator().manual_seed(0))
    eps = exact_eps(schedule)
    torch.testing.assert_close(invert_ddim(eps, x0, schedule, 50, fixed_point=0), invert_ddim(eps, x0, schedule, 50))

    def round_trip(fixed_point: int, clip: tuple[float, float] | None = None) -> float:
        x_T = invert_ddim(eps, x0, schedule, 50, fixed_point=fixed_point)
        back = sample(eps, (8, 8, 8), seeds=range(4), sampler=make_sampler("ddim", schedule, 50, clip=clip), x_T=x_T)
        return (back - x0).pow(2).mean().sqrt().item()

    plain, one, two = round_trip(0), round_trip(1), round_trip(2)
    assert one < 0.1 * plain and two < 0.01 * plain
    inside = (float(x0.min()) + 0.3, float(x0.max()) - 0.3)  # a clamp that the data itself exceeds
    assert round_trip(2, clip=inside) > 5 * two


class SpreadCase:
    """Gaussian data with a different spread per voxel, its exact ε counting its calls: the fixed-point
    iteration contracts at a different rate per voxel, unlike the isotropic case where one weight solves it."""

    def __init__(self) -> None:
        self.schedule = Schedule()
        g = torch.Generator().manual_seed(0)
        self.spread = 0.2 + 1.3 * torch.rand((1, 8, 8, 8), generator=g)
        self.x0 = 0.3 + self.spread * torch.randn((4, 1, 8, 8, 8), generator=g)
        self.calls = 0

    def eps(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        a = self.schedule.abar(t, x)
        return (1 - a).sqrt() * (x - a.sqrt() * 0.3) / (a * self.spread**2 + 1 - a)

    def round_trip(self, steps: int, **inversion: object) -> tuple[float, int]:
        """RMS error of inverting x0 and sampling back in ``steps``, and the inversion's calls."""
        self.calls = 0
        x_T = invert_ddim(self.eps, self.x0, self.schedule, steps, **inversion)  # type: ignore[arg-type]
        used = self.calls
        back = sample(self.eps, (1, 8, 8, 8), seeds=range(4), sampler=make_sampler("ddim", self.schedule, steps),
                      x_T=x_T)
        return (back - self.x0).pow(2).mean().sqrt().item(), used


def test_anderson_acceleration_solves_the_fixed_point_closer_at_no_extra_call() -> None:
    """Plain iterations converge unevenly where the spread differs per voxel; mixing the last two (Anderson,
    depth 1) cuts the round trip's error 2.7× at 2 iterations (RMS 0.00029 → 0.00011, exact ε, 50 steps)
    with the same network calls, and changes nothing with one iteration, where there is nothing to mix."""
    case = SpreadCase()
    (plain, plain_calls) = case.round_trip(50, fixed_point=2, depth=0)
    (mixed, mixed_calls) = case.round_trip(50, fixed_point=2, depth=1)
    assert mixed < 0.5 * plain and mixed_calls == plain_calls == 1 + 2 * 50
    assert case.round_trip(50, fixed_point=1, depth=1) == case.round_trip(50, fixed_point=1)


def test_a_tolerance_ends_the_iterations_of_a_settled_step() -> None:
    """Iterations that no longer move ε̂ only cost calls: with a tolerance of 1e-3 the exact-ε round trip
    takes 76 of 121 calls (30 steps, up to 4 iterations), its error still 0.0002 where plain inversion
    leaves 0.11; no tolerance runs every iteration."""
    case = SpreadCase()
    full, full_calls = case.round_trip(30, fixed_point=4, depth=1)
    early, early_calls = case.round_trip(30, fixed_point=4, depth=1, tolerance=1e-3)
    plain, _ = case.round_trip(30)
    assert full_calls == 1 + 4 * 30 and early_calls < 0.7 * full_calls
    assert full < early < 0.01 * plain


class RoughCase(SpreadCase):
    """The spread case with a rough part added to ε (0.1·sin(3000x)) that no iteration can settle: each
    step's change of ε̂ stalls at that floor, as it does at a real chair's lowest-noise steps."""

    def eps(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return super().eps(x, t) + 0.1 * torch.sin(3e3 * x)


def test_a_stalled_step_ends_its_iterations_and_a_converging_one_does_not() -> None:
    """At the service's inversion (20 steps, 2 iterations, 16 at the two lowest-noise steps, depth 3, 0.1%):
    where ε̂'s change stalls above 1%, a stall stop of 0.8 (benchmarks' ``s0.8``) ends those steps early,
    69 → 48 calls, for an error 3% larger (0.107 → 0.110, the floor the rough part sets); below its threshold
    a stall does not count, and where the iterations converge the stop changes nothing."""
    service = {"fixed_point": 2, "depth": 3, "tolerance": 1e-3, "low_noise_fixed_point": 16}
    stop = {"stall": 0.8, "stall_above": 1e-2}
    smooth = SpreadCase()
    assert smooth.round_trip(20, **service, **stop) == smooth.round_trip(20, **service)
    rough = RoughCase()
    (full, full_calls), (stopped, stopped_calls) = rough.round_trip(20, **service), rough.round_trip(
        20, **service, **stop)
    assert stopped_calls < 0.8 * full_calls
    assert stopped < 1.05 * full
    assert rough.round_trip(20, **service, stall=0.8, stall_above=1.0) == (full, full_calls)


def test_anderson_mix_jumps_to_a_linear_fixed_point_and_is_bounded() -> None:
    """For G(ε) = λε + b the mix of two evaluations is the fixed point b / (1 - λ) itself, per sample;
    a contraction too slow to trust (λ near 1) moves by at most ANDERSON_BOUND times the last change."""
    lam = torch.tensor([0.5, -0.8]).view(2, 1, 1)
    b = torch.randn((2, 3, 3), generator=torch.Generator().manual_seed(1))

    def step(e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        value = lam * e + b
        return value, value - e

    e0 = torch.zeros_like(b)
    v0, r0 = step(e0)
    v1, r1 = step(v0)
    torch.testing.assert_close(anderson_mix([(v0, r0), (v1, r1)]), b / (1 - lam))
    lam = torch.full((2, 1, 1), 0.99)
    v0, r0 = step(e0)
    v1, r1 = step(v0)
    torch.testing.assert_close(anderson_mix([(v0, r0), (v1, r1)]), v1 + ANDERSON_BOUND * (v1 - v0))


def test_a_deeper_anderson_mix_solves_a_map_that_contracts_differently_per_direction() -> None:
    """G(ε) = Λε + b with two rates (0.5 and -0.6 on two halves of the voxels): depth 1 has one weight and
    cannot hit the fixed point, depth 2 has two and lands on it from three evaluations."""
    lam = torch.cat([torch.full((4,), 0.5), torch.full((4,), -0.6)]).view(1, 8)
    b = torch.randn((1, 8), generator=torch.Generator().manual_seed(2))
    history, e = [], torch.zeros_like(b)
    for _ in range(3):
        value = lam * e + b
        history.append((value, value - e))
        e = value
    exact = b / (1 - lam)
    torch.testing.assert_close(anderson_mix(history), exact)
    assert (anderson_mix(history[1:]) - exact).norm() > 1e-2 * exact.norm()


def test_the_low_noise_steps_iterate_to_their_own_cap() -> None:
    """A higher cap on the two lowest-noise steps spends its calls there (4 steps of at most 2 iterations,
    those two at most 8: 1 + 2·8 + 2·2 calls) and brings the round trip closer than the flat cap."""
    case = SpreadCase()
    flat, flat_calls = case.round_trip(4, fixed_point=2, depth=1)
    capped, capped_calls = case.round_trip(4, fixed_point=2, depth=1, low_noise_fixed_point=8)
    assert flat_calls == 1 + 2 * 4 and capped_calls == 1 + 2 * 8 + 2 * 2
    assert capped < flat
