"""Regions and region-aware manipulation on the tiny model: masks, locality, modes, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wavediff.models.errors import InvalidRegion, InvalidRequest
from wavediff.models.inference import manipulation as mix
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation.regions import coarse_positions, parse_region, region_mask


@pytest.fixture(scope="module")
def pipe() -> Pipeline:
    return Pipeline.random("tiny", seed=1)


def test_region_validation() -> None:
    for bad in ([], [{"min": [0, 0, 0], "max": [0, 1, 1]}], [{"min": [-2, 0, 0], "max": [0, 1, 1]}],
                [{"min": [0, 0], "max": [1, 1]}], [{"min": ["a", 0, 0], "max": [1, 1, 1]}]):
        with pytest.raises(InvalidRegion):
            parse_region(bad)
    with pytest.raises(InvalidRegion, match="no coarse voxel"):
        region_mask(parse_region([{"min": [0.0, 0.0, 0.0], "max": [0.01, 0.01, 0.01]}]), 20, 32, 2)


def test_mapping_follows_the_filter() -> None:
    x = coarse_positions(46, 256, 3)  # paper sizes: the frame [-1, 1] lies inside the padded coarse grid
    assert x[0] < -1 and x[-1] > 1
    inside = (x >= -1) & (x <= 1)
    assert 30 <= inside.sum() <= 34  # 256 / 2^3 = 32 content voxels


def test_mask_soft_margin() -> None:
    boxes = parse_region([{"min": [-1, -1, -1], "max": [1, -0.3, 1]}])
    hard = region_mask(boxes, 20, 32, 2)
    soft = region_mask(boxes, 20, 32, 2, margin=0.3)
    assert set(np.unique(hard)) == {0.0, 1.0} and ((soft > 0) & (soft < 1)).any()
    assert (soft >= hard).all()


def _codes(seed: int, offset: bool = False) -> tuple[ShapeCode, ShapeCode]:
    rng = np.random.default_rng(seed)
    return tuple(ShapeCode(rng.standard_normal(16).astype(np.float32),
                           0.1 * rng.standard_normal(OFFSET).astype(np.float32) if offset else None)
                 for _ in range(2))


OFFSET = sum(Pipeline.random("tiny", seed=1).offset_sizes)


def test_mixing_is_local_modes_differ_and_the_donor_is_never_resampled(pipe: Pipeline) -> None:
    z_a, z_b = _codes(0, offset=True)
    p = pipe.preset
    mask = region_mask(parse_region([{"min": [-1, -1, -1], "max": [1, 0, 1]}]), p.coarse_size, p.resolution, p.levels)
    out = {mode: mix.mixed_sample(pipe, [0], [5], [z_a], [z_b], mask, "ddpm", 20, delta_t=5, harmonize=2, mode=mode,
                                with_donors=True) for mode in mix.MODES}
    alone_a = pipe.sample_coarse([0], "ddpm", 20, eta=1.0, codes=[z_a])
    alone_b = pipe.sample_coarse([5], "ddpm", 20, eta=1.0, codes=[z_b])
    m = torch.as_tensor(mask)
    direct = out["direct"][0, 0]
    torch.testing.assert_close(direct, m * alone_b[0, 0] + (1 - m) * alone_a[0, 0], rtol=1e-4, atol=1e-4)
    for mode in mix.MODES:  # the donor is the known region: harmonisation re-samples only the main process
        torch.testing.assert_close(out[mode][1], alone_b[0], rtol=1e-4, atol=1e-4)
    assert not torch.allclose(out["full"][0], out["no_harmonize"][0])
    again = mix.mixed_sample(pipe, [0], [5], [z_a], [z_b], mask, "ddpm", 20, delta_t=5, harmonize=2)
    torch.testing.assert_close(again, out["full"][:1])


def test_job_functions(pipe: Pipeline) -> None:
    z_a, z_b = _codes(1)
    boxes = parse_region([{"min": [-1, -1, -1], "max": [1, -0.2, 1]}])
    shapes = mix.interpolate(pipe, z_a, z_b, [0.0, 0.5, 1.0], steps=4, method="slerp")
    assert len(shapes) == 3 and all(len(s.mesh.faces) for s in shapes)
    rep = mix.part_replace(pipe, z_a, z_b, boxes, steps=10, delta_t=5, harmonize=1)
    assert len(rep.mesh.faces) > 0
    inter = mix.part_interpolate(pipe, z_a, z_b, boxes, [0.25, 0.75], steps=10, delta_t=5, harmonize=1)
    regen = mix.part_regenerate(pipe, z_a, boxes, n=2, seed=3, steps=10, delta_t=5, harmonize=1)
    assert len(inter) == 2 and [s.seed for s in regen] == [3, 4]
    assert not np.allclose(regen[0].coarse, regen[1].coarse)
    z_seed = mix.code_of_seed(pipe, 7, "ddim", 3)
    assert z_seed.z.shape == (16,) and z_seed.offset is None
    with pytest.raises(InvalidRequest):
        mix.part_replace(pipe, z_a, z_b, boxes, sampler="dpmsolver", steps=4)


def _noisy(pipe: Pipeline, seeds: tuple[int, int]) -> tuple[ShapeCode, ShapeCode]:
    """Two codes with x_T (as generated shapes of a deterministic sampler have)."""
    a, b = pipe.generate(list(seeds), "ddim", 6)
    return a.code, b.code


def test_inverted_noise_gives_the_endpoints_back(pipe: Pipeline) -> None:
    """Interpolation's α = 0 and 1 are A's and B's own samples from their x_T, whatever the seed; the
    part-replace donor is B's own sample."""
    z_a, z_b = _noisy(pipe, (2, 3))
    own = [pipe.sample_coarse([0], "ddim", 6, codes=[z], use_noise=True) for z in (z_a, z_b)]
    path = mix.interpolate(pipe, z_a, z_b, [0.0, 0.5, 1.0], seed=11, sampler="ddim", steps=6, use_noise=True)
    np.testing.assert_allclose(path[0].coarse, own[0][0, 0].numpy(), atol=1e-4)
    np.testing.assert_allclose(path[2].coarse, own[1][0, 0].numpy(), atol=1e-4)
    assert not np.allclose(path[1].coarse, path[0].coarse, atol=1e-3)
    seeded = mix.interpolate(pipe, z_a, z_b, [0.0], seed=11, sampler="ddim", steps=6)
    assert not np.allclose(seeded[0].coarse, path[0].coarse, atol=1e-3)  # the paper's setting: the seed's noise
    p = pipe.preset
    mask = region_mask(parse_region([{"min": [-1, -1, -1], "max": [1, 0, 1]}]), p.coarse_size, p.resolution, p.levels)
    mixed = mix.mixed_sample(pipe, [0], [1], [z_a], [z_b], mask, "ddim", 6, delta_t=2, harmonize=1,
                           with_donors=True, use_noise=True)
    torch.testing.assert_close(mixed[1], own[1][0], rtol=1e-4, atol=1e-4)
    # harmonisation backs up by DDIM's inverse step, not fresh noise: the seeds no longer matter
    reseeded = mix.mixed_sample(pipe, [7], [8], [z_a], [z_b], mask, "ddim", 6, delta_t=2, harmonize=1, use_noise=True)
    torch.testing.assert_close(reseeded, mixed[:1], rtol=1e-4, atol=1e-4)
    unharmonised = mix.mixed_sample(pipe, [0], [1], [z_a], [z_b], mask, "ddim", 6, delta_t=2, mode="no_harmonize",
                                  use_noise=True)
    assert not torch.allclose(unharmonised, mixed[:1], atol=1e-4)
    with pytest.raises(InvalidRequest, match="deterministic"):
        mix.interpolate(pipe, z_a, z_b, [0.5], sampler="ddpm", steps=4, use_noise=True)
    assert mix.code_of_seed(pipe, 7, "ddim", 3, use_noise=True).noise is not None
