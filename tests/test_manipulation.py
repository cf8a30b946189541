"""Regions and region-aware manipulation on the tiny model: masks, locality, modes, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models import manipulation as M
from models.errors import InvalidRegion, InvalidRequest
from models.pipeline import Pipeline
from models.regions import coarse_positions, parse_region, region_mask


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


def test_slerp_keeps_norm_between() -> None:
    a, b = np.array([1.0, 0.0]), np.array([0.0, 2.0])
    mid = M.slerp(a, b, 0.5)
    assert np.isclose(np.linalg.norm(mid), 1.5) and np.allclose(M.slerp(a, b, 0.0), a)


def test_mixing_is_local_and_modes_differ(pipe: Pipeline) -> None:
    rng = np.random.default_rng(0)
    z_a, z_b = rng.standard_normal(16), rng.standard_normal(16)
    p = pipe.preset
    mask = region_mask(parse_region([{"min": [-1, -1, -1], "max": [1, 0, 1]}]), p.coarse_size, p.resolution, p.levels)
    out = {mode: M.mixed_sample(pipe, [0], [5], [z_a], [z_b], mask, "ddpm", 20, delta_t=5, harmonize=2, mode=mode)
           for mode in M.MODES}
    alone_a = pipe.sample_coarse([0], "ddpm", 20, eta=1.0, latent=torch.tensor(z_a, dtype=torch.float32)[None])
    alone_b = pipe.sample_coarse([5], "ddpm", 20, eta=1.0, latent=torch.tensor(z_b, dtype=torch.float32)[None])
    m = torch.as_tensor(mask)
    direct = out["direct"][0, 0]
    torch.testing.assert_close(direct, m * alone_b[0, 0] + (1 - m) * alone_a[0, 0], rtol=1e-4, atol=1e-4)
    assert not torch.allclose(out["full"], out["no_harmonize"])
    again = M.mixed_sample(pipe, [0], [5], [z_a], [z_b], mask, "ddpm", 20, delta_t=5, harmonize=2)
    torch.testing.assert_close(again, out["full"])


def test_job_functions(pipe: Pipeline) -> None:
    rng = np.random.default_rng(1)
    z_a, z_b = rng.standard_normal(16), rng.standard_normal(16)
    boxes = parse_region([{"min": [-1, -1, -1], "max": [1, -0.2, 1]}])
    shapes = M.interpolate(pipe, z_a, z_b, [0.0, 0.5, 1.0], steps=4, method="slerp")
    assert len(shapes) == 3 and all(len(s.mesh.faces) for s in shapes)
    rep = M.part_replace(pipe, z_a, z_b, boxes, steps=10, delta_t=5, harmonize=1)
    assert len(rep.mesh.faces) > 0
    inter = M.part_interpolate(pipe, z_a, z_b, boxes, [0.25, 0.75], steps=10, delta_t=5, harmonize=1)
    regen = M.part_regenerate(pipe, z_a, boxes, n=2, seed=3, steps=10, delta_t=5, harmonize=1)
    assert len(inter) == 2 and [s.seed for s in regen] == [3, 4]
    assert not np.allclose(regen[0].coarse, regen[1].coarse)
    z_seed = M.latent_of_seed(pipe, 7, "ddim", 3)
    assert z_seed.shape == (16,)
    with pytest.raises(InvalidRequest):
        M.part_replace(pipe, z_a, z_b, boxes, sampler="dpmsolver", steps=4)
