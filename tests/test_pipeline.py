"""The inference façade: per-sample seeds under batching, ONNX parity, inversion, progress/cancel."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from wavediff.models.errors import Canceled, InvalidRequest
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.inference.inversion import invert
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.representation.mesh_io import export_mesh


@pytest.fixture(scope="module")
def pipe() -> Pipeline:
    return Pipeline.random("tiny", seed=0)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim", "dpmsolver"])
def test_seed_invariant_under_batching(pipe: Pipeline, sampler: str) -> None:
    batch = pipe.sample_coarse(list(range(100, 108)), sampler, 6, eta=1.0)
    alone = pipe.sample_coarse([103], sampler, 6, eta=1.0)
    # identical noise; only float summation order inside batched conv kernels may differ
    torch.testing.assert_close(batch[3], alone[0], rtol=1e-4, atol=1e-4)
    assert (batch[0] - batch[1]).abs().max() > 1e-2


def test_generate_meshes_and_cancel(pipe: Pipeline) -> None:
    shapes = pipe.generate([1, 2], "ddim", 4)
    assert [s.seed for s in shapes] == [1, 2]
    assert all(len(s.mesh.faces) > 0 and {"sampling", "detail", "meshing"} <= set(s.timings) for s in shapes)
    seen: list[tuple[str, int, int]] = []
    pipe.generate([1], "ddim", 3, progress=lambda st, i, n: seen.append((st, i, n)))
    assert ("sampling", 0, 3) in seen and ("meshing", 1, 1) in seen
    with pytest.raises(Canceled):
        pipe.generate([1], "ddim", 5, progress=lambda st, i, n: not (st == "sampling" and i == 2))


def test_cpu_serves_channels_last_with_the_same_outputs(pipe: Pipeline) -> None:
    """oneDNN's conv3d is faster channels-last on the CPU; the layout must not change what the networks say."""
    conv = next(m for m in pipe.nets["generator"].modules() if isinstance(m, torch.nn.Conv3d) and m.in_channels > 1)
    assert conv.weight.is_contiguous(memory_format=torch.channels_last_3d) and not conv.weight.is_contiguous()
    d = pipe.preset.coarse_size
    x, t = torch.randn(2, 1, d, d, d, generator=torch.Generator().manual_seed(3)), torch.tensor([10, 900])
    z = torch.randn(2, pipe.preset.generator.latent_dim, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        served = pipe.nets["generator"](x, t, z), pipe.nets["detail"](x)
        pipe.set_layout(torch.contiguous_format)
        try:
            plain = pipe.nets["generator"](x, t, z), pipe.nets["detail"](x)
        finally:
            pipe.set_layout(torch.channels_last_3d)
    for a, b in zip(served, plain, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
        assert a.abs().max() > 1e-3  # a real output, not zeros on both sides


def test_onnx_detail_parity(pipe: Pipeline, tmp_path: Path, furniture_dir) -> None:
    pipe.save(tmp_path / "m")
    onnx_pipe = Pipeline.load(tmp_path / "m", detail_backend="onnx")
    torch_pipe = Pipeline.load(tmp_path / "m")
    d = pipe.preset.coarse_size
    rand = torch.randn(3, 1, d, d, d) * pipe.preset.coarse_scale
    real = torch_pipe.coarse_of_mesh(trimesh.load(furniture_dir / "kenney_chair.glb", force="mesh"))
    for x in (rand, real * pipe.preset.coarse_scale):
        a, b = torch_pipe.predict_detail(x), onnx_pipe.predict_detail(x)
        assert (a - b).abs().max().item() * pipe.preset.detail_scale <= 1e-4


def test_invert_encoder_only_and_refined(pipe: Pipeline) -> None:
    data = export_mesh(trimesh.creation.box(extents=(1.0, 0.6, 0.4)), "glb")
    res = invert(pipe, data, seed=0, sampler="ddim", steps=3, refine_steps=0)
    assert res.code.z.shape == (pipe.preset.encoder.latent_dim,) and res.code.offset is None
    assert np.isfinite(res.chamfer)
    refined = invert(pipe, data, seed=0, sampler="ddim", steps=3, refine_steps=5)  # default: the projections
    assert len(refined.refine_losses) == 5 and np.array_equal(refined.code.z, res.code.z)
    assert refined.code.offset.shape == (sum(pipe.offset_sizes),) and np.abs(refined.code.offset).max() > 0
    by_z = invert(pipe, data, seed=0, sampler="ddim", steps=3, refine_steps=5, refine_target="latent")
    assert by_z.code.offset is None and not np.allclose(by_z.code.z, res.code.z)
    assert refined.refine_losses[0] == by_z.refine_losses[0]  # same start, same noise and t
    with pytest.raises(InvalidRequest):
        invert(pipe, data, steps=1, refine_steps=1, refine_target="weights")


def test_a_code_conditions_through_its_projections(pipe: Pipeline) -> None:
    """P(z) + 0 samples exactly as z; an offset shifts each block's scale by its own slice."""
    z = torch.randn(1, pipe.preset.generator.latent_dim)
    proj, mask = pipe.conditioning([ShapeCode(z[0].numpy()), None])
    direct = pipe.nets["generator"].latent_projections(z)
    for p, d in zip(proj, direct, strict=True):
        torch.testing.assert_close(p[:1], d)
    assert mask.tolist() == [1.0, 0.0]
    offset = np.arange(sum(pipe.offset_sizes), dtype=np.float32)
    shifted, _ = pipe.conditioning([ShapeCode(z[0].numpy(), offset)])
    sizes = np.cumsum([0, *pipe.offset_sizes])
    for k, (p, d) in enumerate(zip(shifted, direct, strict=True)):
        torch.testing.assert_close(p - d, torch.from_numpy(offset[sizes[k]:sizes[k + 1]])[None])


def test_own_noise_makes_sampling_seed_free_and_generated_codes_keep_theirs(pipe: Pipeline) -> None:
    shapes = pipe.generate([4, 5], "ddim", 4)  # deterministic: each code keeps its seed's x_T
    c = pipe.preset.coarse_size
    assert shapes[0].code.noise.shape == (1, c, c, c)
    np.testing.assert_array_equal(shapes[0].code.noise, pipe.start_noise([4])[0].numpy())
    assert pipe.generate([4], "ddpm", 4)[0].code.noise is None  # stochastic: x_T does not fix the shape
    code = shapes[0].code
    one = pipe.sample_coarse([0], "ddim", 4, codes=[code], use_noise=True)
    other = pipe.sample_coarse([9], "ddim", 4, codes=[code], use_noise=True)
    torch.testing.assert_close(one, other)  # x_T is the code's, not the seed's
    assert not torch.allclose(one, pipe.sample_coarse([9], "ddim", 4, codes=[code]))


def test_invert_with_inverted_noise_comes_back_from_it(pipe: Pipeline) -> None:
    data = trimesh.creation.box(extents=(1.0, 0.5, 0.7)).export(file_type="obj").encode()
    res = invert(pipe, data, file_type="obj", seed=0, sampler="ddim", steps=3, refine_steps=0)
    assert res.code.noise is not None and {"encoding", "noise"} <= set(res.timings)
    seed_mode = invert(pipe, data, file_type="obj", seed=0, sampler="ddpm", steps=3, refine_steps=0, noise="seed")
    np.testing.assert_allclose(seed_mode.code.z, res.code.z, atol=1e-6)
    with pytest.raises(InvalidRequest, match="deterministic"):
        invert(pipe, data, file_type="obj", sampler="ddpm", steps=3, refine_steps=0)


def test_inversion_iterations_default_and_override(pipe: Pipeline) -> None:
    """x_T comes from the fixed-point inversion by default (NOISE_FIXED_POINT iterations, the number the API
    documents for an unset ``inversion_iters``), and ``fixed_point=0`` gives the plain DDIM inversion."""
    from pydantic import ValidationError

    from wavediff.client.contract import ITERATED_INVERSION_STEPS, MAX_INVERSION_ITERS, InvertRequest
    from wavediff.models.inference.pipeline import NOISE_FIXED_POINT, NOISE_STEPS

    data = trimesh.creation.box(extents=(1.0, 0.5, 0.7)).export(file_type="obj").encode()
    default = invert(pipe, data, file_type="obj", steps=3, refine_steps=0)
    plain = invert(pipe, data, file_type="obj", steps=3, refine_steps=0, fixed_point=0)
    same = invert(pipe, data, file_type="obj", steps=3, refine_steps=0, fixed_point=NOISE_FIXED_POINT)
    assert default.code.noise is not None and plain.code.noise is not None
    np.testing.assert_array_equal(default.code.noise, same.code.noise)
    assert not np.allclose(default.code.noise, plain.code.noise)
    described = InvertRequest.model_fields["inversion_iters"].description or ""
    assert f"the service's default, {NOISE_FIXED_POINT}" in described
    assert InvertRequest().inversion_iters is None
    with pytest.raises(ValidationError):
        InvertRequest(inversion_iters=MAX_INVERSION_ITERS + 1)
    # An iterated inversion converges per step, so it takes fewer steps than a plain one; neither more than
    # the job samples with.
    assert pipe.noise_steps(None, 0) == NOISE_STEPS and pipe.noise_steps(100, 0) == NOISE_STEPS
    assert pipe.noise_steps(None, 3) == pipe.noise_steps(50, 3) == ITERATED_INVERSION_STEPS < NOISE_STEPS
    assert pipe.noise_steps(10, 3) == pipe.noise_steps(10, 0) == 10
    ranged = Pipeline(pipe.preset.with_(extra={**pipe.preset.extra, "coarse_range": [-1.0, 1.0]}), pipe.nets)
    assert ranged.make_sampler("ddim", 3).clip == (-1.0, 1.0)
    assert ranged.make_sampler("ddim", 3, clamp=False).clip is None


def test_bf16_runs_the_networks_in_bfloat16_and_returns_fp32(pipe: Pipeline) -> None:
    low = Pipeline(pipe.preset, pipe.nets, precision="bf16")
    x = torch.randn(2, 1, *(pipe.preset.coarse_size,) * 3, generator=torch.Generator().manual_seed(0))
    t = torch.tensor([10, 900])
    ref, out = pipe.eps(x, t), low.eps(x, t)
    assert out.dtype == torch.float32 and not torch.equal(ref, out)  # it did run in another precision
    assert (out - ref).abs().max() <= 0.05 * ref.abs().max()
    assert low.card.precision == "bf16" and pipe.card.precision == "fp32"
    with pytest.raises(ValueError, match="precision"):
        Pipeline(pipe.preset, pipe.nets, precision="fp8")


def test_auto_precision_is_bf16_only_where_measured_and_fast(monkeypatch: pytest.MonkeyPatch) -> None:
    from wavediff.models import precision as module
    from wavediff.models.config import get_preset

    nwd, tiny = get_preset("nwd"), get_preset("tiny")
    for fast, expected in ((True, "bf16"), (False, "fp32")):
        monkeypatch.setattr(module, "bf16_supported", lambda device, fast=fast: fast)
        # what Pipeline resolves: the model's measured default where bf16 is fast
        assert module.resolve_precision("auto", "cpu", auto=nwd.default_precision) == expected
        assert module.resolve_precision("auto", "cpu", auto=tiny.default_precision) == "fp32"  # not measured: fp32
        assert module.resolve_precision("fp32", "cpu", auto=nwd.default_precision) == "fp32"


def test_invert_smooths_its_surface_as_the_model_says(pipe: Pipeline, monkeypatch: pytest.MonkeyPatch) -> None:
    """An invert job meshes the decoded field's cubic spline at the model's ``invert_mesh_upsample`` (or at the
    job's own ``mesh_upsample``); generation keeps the grid's own surface."""
    from wavediff.models.representation import meshing

    data = trimesh.creation.box(extents=(1.0, 0.5, 0.7)).export(file_type="obj").encode()
    seen: list[int] = []
    real = meshing.smooth_mesh

    def recorded(vol: np.ndarray, level: float, upsample: int, face_count: int) -> trimesh.Trimesh:
        seen.append(upsample)
        return real(vol, level, upsample, face_count)

    monkeypatch.setattr(meshing, "smooth_mesh", recorded)
    plain = invert(pipe, data, file_type="obj", steps=3, refine_steps=0)  # the tiny preset: 1
    assert seen == []
    monkeypatch.setattr(pipe, "preset", pipe.preset.with_(invert_mesh_upsample=3))
    assert pipe.card.invert_mesh_upsample == 3
    smooth = invert(pipe, data, file_type="obj", steps=3, refine_steps=0)
    asked = invert(pipe, data, file_type="obj", steps=3, refine_steps=0, mesh_upsample=1)
    assert seen == [3] and pipe.mesh_upsample == 1  # restored after the job
    np.testing.assert_array_equal(asked.mesh.vertices, plain.mesh.vertices)
    assert len(smooth.mesh.faces) <= len(plain.mesh.faces)
    assert smooth.mesh.vertices.shape != plain.mesh.vertices.shape \
        or not np.allclose(smooth.mesh.vertices, plain.mesh.vertices)
    assert len(pipe.generate([1], "ddim", 2)[0].mesh.faces) and seen == [3]


def test_fp16_is_a_cuda_precision() -> None:
    """fp16 autocast is offered for CUDA, where it is fast; on a CPU it is refused with the two that are."""
    from wavediff.models import precision as module

    assert module.resolve_precision("fp16", "cuda:0") == "fp16"
    with pytest.raises(ValueError, match="CUDA only"):
        module.resolve_precision("fp16", "cpu")
