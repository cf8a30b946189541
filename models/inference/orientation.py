"""``up='auto'``: which of the six up axes the model explains best.

The six ups are 90° turns (signed permutations of the axes), and a mesh's normalisation (centre and scale of
its bounding box) commutes with them, so each candidate's TSDF is the +y TSDF with its axes permuted and
flipped on the symmetric ``linspace(-1, 1, N)`` grid: exact, no second TSDF. Each candidate is scored by the
model's own training loss with x₀ = its coarse volume and z = Enc(x₀), the ε-MSE averaged over fixed draws of
t and noise shared by every candidate (paired, so their differences do not depend on the draws): the
lower, the more the shape looks like the shapes the model was trained on, upright.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import torch

from wavediff.models.representation.frame import UP_ROTATIONS

if TYPE_CHECKING:
    from wavediff.models.inference.pipeline import Pipeline
    from wavediff.models.representation.upload import MeshVolume

DRAWS = 16  # (t, ε) pairs per candidate; t spread evenly over (0, T)


def rotate_volume(volume: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """The grid of a field turned by the signed permutation ``rotation`` (x' = R x): out(g) = in(Rᵀ g)."""
    r = np.rint(rotation).astype(int)
    if not (np.abs(r).sum(axis=0) == 1).all() or not np.allclose(r, rotation):
        raise ValueError("only signed permutations (90° turns) map the grid onto itself")
    src_axis_of = [int(np.flatnonzero(r[b])[0]) for b in range(3)]  # out axis b reads input axis a
    flipped = volume
    for b, a in enumerate(src_axis_of):
        if r[b, a] < 0:
            flipped = np.flip(flipped, axis=a)
    return np.ascontiguousarray(np.transpose(flipped, src_axis_of))


@dataclass(frozen=True)
class UpChoice:
    up: str
    scores: dict[str, float]  # each candidate's mean ε-MSE (lower: explained better)


@torch.no_grad()
def score_ups(pipe: Pipeline, tsdf: np.ndarray, candidates: tuple[str, ...] = tuple(UP_ROTATIONS),
              draws: int = DRAWS, seed: int = 0) -> UpChoice:
    """Score the field as read with each ``up`` (``tsdf`` is its +y field)."""
    p, sched = pipe.preset, pipe.schedule
    volumes = [rotate_volume(tsdf, UP_ROTATIONS[u]) for u in candidates]
    coarse = torch.cat([pipe.coarse_of_tsdf(v) for v in volumes]).to(pipe.device)  # (K,1,C,C,C) unscaled
    z = pipe.encode(coarse)
    x0 = coarse * p.coarse_scale
    g = torch.Generator(device="cpu")
    g.manual_seed(seed)
    # drawn on the CPU and moved, so that a seed gives the same draws on every device
    t = torch.linspace(0, sched.T - 1, draws + 2, device="cpu")[1:-1].round().long()
    noise = torch.randn((draws, *x0.shape[1:]), generator=g, device="cpu")
    k = len(candidates)
    x0_r = x0.repeat_interleave(draws, 0)
    t_r = t.repeat(k).to(pipe.device)
    eps = noise.repeat(k, 1, 1, 1, 1).to(pipe.device)
    x_t = sched.q_sample(x0_r, t_r, eps)
    pred = torch.cat([pipe.eps(x_t[i:i + draws], t_r[i:i + draws], z.repeat_interleave(draws, 0)[i:i + draws])
                      for i in range(0, len(x_t), draws)])
    mse = ((pred - eps) ** 2).flatten(1).mean(1).view(k, draws).mean(1)
    scores = {u: float(s) for u, s in zip(candidates, mse.cpu(), strict=True)}
    return UpChoice(min(scores, key=scores.__getitem__), scores)


def turn_volume(volume: MeshVolume, up: str) -> MeshVolume:
    """A +y upload's volume as read with ``up``: its field, surface sample and 4×4 turned alike."""
    r = UP_ROTATIONS[up]
    m = np.eye(4)
    m[:3, :3] = r
    turned_m = m @ volume.model_from_input if volume.model_from_input is not None else None
    return replace(volume, tsdf=rotate_volume(volume.tsdf, r), surface=(volume.surface @ r.T).astype(np.float32),
                   model_from_input=turned_m)
