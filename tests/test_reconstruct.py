"""Reconstruction encoders: their inputs' invariances, the core's reconstruct path on the tiny model, training
resume, and the model-folder round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from wavediff.models.errors import InvalidInput, InvalidRequest
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.nn.recon import ReconConfig, build_encoder, load_recon, points_to_grid


@pytest.fixture(scope="module")
def pipe() -> Pipeline:
    return Pipeline.random("tiny", seed=0)


def chair_points(n: int = 2048, seed: int = 0) -> np.ndarray:
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.evaluation.sampling import sample_surface
    from wavediff.models.representation.meshing import volume_to_mesh

    return sample_surface(volume_to_mesh(make_shape("chair", 3).tsdf(32)), n, seed=seed)


def test_density_grid_is_order_free_and_keeps_mass() -> None:
    pts = torch.rand(2, 500, 3) * 2 - 1
    grid = points_to_grid(pts)
    assert grid.shape == (2, 1, 32, 32, 32)
    assert torch.allclose(grid, points_to_grid(pts[:, torch.randperm(500)]), atol=1e-5)
    assert torch.allclose(grid.sum(dim=(1, 2, 3, 4)), torch.full((2,), 32 ** 3 / 8.0), rtol=1e-5)
    # the count is normalised away: 4x the same points is the same density
    assert torch.allclose(points_to_grid(pts.repeat(1, 4, 1)), grid, atol=1e-5)
    one = points_to_grid(torch.tensor([[[1.0, -1.0, 0.0]]]))[0, 0]  # 'ij': x → axis 0
    assert one[31, 0].sum() > 0 and one[0].sum() == 0


@pytest.mark.parametrize("kind", ["points", "image"])
def test_encoders_predict_a_coarse_volume(kind: str) -> None:
    net = build_encoder(ReconConfig(kind, coarse_size=12, width=4))
    x = torch.rand(3, 700, 3) * 1.8 - 0.9 if kind == "points" else torch.rand(3, 2, 64, 64)
    assert net(x).shape == (3, 1, 12, 12, 12)
    with pytest.raises(ValueError, match="unknown reconstruction input kind"):
        build_encoder(ReconConfig("voxels", 12))


def test_reconstruct_from_points_and_an_image(pipe: Pipeline) -> None:
    from wavediff.models.evaluation.render import render_mesh
    from wavediff.models.inference.reconstruct import predict_coarse, reconstruct

    pts = chair_points()
    res = reconstruct(pipe, "points", pts, seed=3, steps=2)
    assert len(res.mesh.faces) > 0 and res.code.noise is not None and res.coarse.shape == (pipe.preset.coarse_size,) * 3
    shuffled = predict_coarse(pipe, "points", pts[np.random.default_rng(1).permutation(len(pts))])
    moved = predict_coarse(pipe, "points", pts * 3.0 + 5.0)  # normalised like a mesh: pose-free frame
    assert torch.allclose(shuffled[0, 0], torch.from_numpy(res.coarse), atol=1e-5)
    assert torch.allclose(moved[0, 0], torch.from_numpy(res.coarse), atol=1e-4)
    assert set(res.timings) >= {"encoding", "noise", "detail", "meshing"} and "sampling" not in res.timings
    inverted = reconstruct(pipe, "points", pts, seed=3, steps=2, noise="inverted")  # sampled back from x_T
    assert np.array_equal(inverted.code.noise, res.code.noise) and "sampling" in inverted.timings
    seeded = reconstruct(pipe, "points", pts, seed=3, sampler="ddpm", steps=2, noise="seed")
    assert seeded.code.noise is None  # the paper's route: only z carries the shape
    with pytest.raises(InvalidRequest, match="deterministic sampler 'ddim'"):
        reconstruct(pipe, "points", pts, sampler="ddpm", steps=2)
    import trimesh

    img = render_mesh(trimesh.creation.box((0.6, 1.2, 0.4)), 96)
    assert len(reconstruct(pipe, "image", img, steps=2).mesh.faces) > 0
    with pytest.raises(InvalidInput, match="no object"):
        reconstruct(pipe, "image", np.full((64, 64, 3), 255, np.uint8), steps=2)


def test_a_model_without_the_encoder_says_so() -> None:
    from wavediff.models.inference.reconstruct import reconstruct

    bare = Pipeline.random("tiny", seed=0)
    bare.recon.pop("image")
    assert bare.card.reconstruct == ["points"]
    with pytest.raises(InvalidRequest, match="no image encoder.*it has: points"):
        reconstruct(bare, "image", np.zeros((64, 64, 3), np.uint8))


def test_model_folder_round_trip(pipe: Pipeline, tmp_path: Path) -> None:
    folder = pipe.save(tmp_path / "m")
    loaded = load_recon(folder)
    assert sorted(loaded) == ["image", "points"]
    x = torch.rand(1, 300, 3) * 1.8 - 0.9
    with torch.no_grad():
        assert torch.equal(loaded["points"](x), pipe.recon["points"](x))
    assert Pipeline.load(folder).card.reconstruct == ["image", "points"]


def _tiny_set(root: Path, size: int, n: int = 6) -> Path:
    rng = np.random.default_rng(0)
    root.mkdir()
    np.save(root / "points.npy", rng.uniform(-0.9, 0.9, (n, 600, 3)).astype(np.float16))
    np.save(root / "images.npy", rng.uniform(0, 1, (n, 2, 2, 64, 64)).astype(np.float16))
    np.save(root / "coarse.npy", rng.normal(0, 0.05, (n, size, size, size)).astype(np.float32))
    (root / "meta.json").write_text('{"ids": []}')
    return root


@pytest.mark.parametrize("kind", ["points", "image"])
def test_training_resumes_exactly_and_exports(pipe: Pipeline, tmp_path: Path, kind: str) -> None:
    from wavediff.models.training.recon import ReconTrainConfig, ReconTrainer, export_encoder

    data, model = _tiny_set(tmp_path / "set", pipe.preset.coarse_size), pipe.save(tmp_path / "model")
    (model / f"recon_{kind}.safetensors").unlink()

    def cfg(out: str, steps: int) -> ReconTrainConfig:
        return ReconTrainConfig(kind=kind, data=str(data), model=str(model), out=str(tmp_path / out),
                                val_data=str(data), steps=steps, batch_size=3, width=4, ckpt_every=2,
                                points_max=600, precision="fp32")

    straight = ReconTrainer(cfg("a", 4))
    straight.train()
    ReconTrainer(cfg("b", 4)).train(until=2)
    resumed = ReconTrainer(cfg("b", 4), resume=True)
    assert resumed.step == 2
    resumed.train()
    for p, q in zip(straight.net.parameters(), resumed.net.parameters(), strict=True):
        assert torch.allclose(p, q, atol=1e-6)
    meta = export_encoder(tmp_path / "a", model)
    assert meta["steps"] == 4 and meta["weights"] in ("ema", "raw")
    assert kind in load_recon(model)
