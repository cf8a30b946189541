"""Device placement without a GPU: the core runs on ``meta``, and a seed names the same noise everywhere.

On the ``meta`` device a tensor has a shape and no data, and an operation that meets a CPU tensor raises, so
running the networks, samplers, inversion, manipulation and a training step there finds every tensor made
without the pipeline's device: the bug that would otherwise first show on a GPU. Each job runs until the
first step that must read values back to the host (decoding for marching cubes, making a code's numbers);
there the meta tensor refuses to be copied, and the test checks that this, and only this, is where it stopped.
The noise itself is drawn on the CPU whatever the device (``models.diffusion.schedule``), so the CPU-side draws
of a meta run are the values a CUDA run would use, and they must equal a CPU run's.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from wavediff.models.data.prepare import prepare
from wavediff.models.diffusion import schedule as schedule_module
from wavediff.models.diffusion.samplers import SAMPLERS
from wavediff.models.inference import inversion
from wavediff.models.inference import manipulation as mix
from wavediff.models.inference.codes import ShapeCode
from wavediff.models.inference.pipeline import Pipeline
from wavediff.models.inference.reconstruct import predict_coarse
from wavediff.models.representation import wavelet
from wavediff.models.representation.mesh_io import export_mesh
from wavediff.models.representation.regions import parse_region, region_mask
from wavediff.models.training.trainer import TrainConfig, Trainer

REPO = Path(__file__).resolve().parents[1]
META = torch.device("meta")
# What a meta tensor says when its values are read: the first step that must leave the device was reached.
HOST_READ = re.compile(r"copy out of meta tensor|item\(\) cannot be called on meta tensors")

# torch constructors that make a tensor on the default (CPU) device unless told otherwise.
CONSTRUCTORS = {"zeros", "ones", "randn", "rand", "randint", "arange", "full", "empty", "linspace", "tensor", "eye"}
# CPU-only places in models/, (file, enclosing function) → why the CPU is right there.
CPU_ALLOWED = {
    ("models/diffusion/prior.py", "__init__"): "the prior's buffers are built with the module, on the CPU as every "
                                               "parameter is, and Module.to moves them with the networks",
    ("models/inference/onnx.py", "export_detail_onnx"): "the ONNX export traces a float32 CPU copy of the network",
}


class _DevicelessCalls(ast.NodeVisitor):
    """``torch.<constructor>(...)`` calls with no ``device=``, by their innermost enclosing function."""

    def __init__(self, path: str) -> None:
        self.path, self.stack, self.found = path, ["<module>"], {}

    def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:  # noqa: N802 - ast's name
        self.stack.append(node.name)
        self.generic_visit(node)
        self.stack.pop()

    visit_AsyncFunctionDef = visit_FunctionDef  # noqa: N815 - ast's name

    def visit_Call(self, node: ast.Call) -> None:  # noqa: N802 - ast's name
        f = node.func
        if (isinstance(f, ast.Attribute) and f.attr in CONSTRUCTORS and isinstance(f.value, ast.Name)
                and f.value.id == "torch" and not any(k.arg == "device" for k in node.keywords)):
            self.found.setdefault((self.path, self.stack[-1]), []).append(node.lineno)
        self.generic_visit(node)


def _constructors_without_device() -> dict[tuple[str, str], list[int]]:
    """(file, enclosing function) → lines of ``torch.<constructor>(...)`` calls with no ``device=``."""
    found: dict[tuple[str, str], list[int]] = {}
    for path in sorted((REPO / "models").rglob("*.py")):
        visitor = _DevicelessCalls(path.relative_to(REPO).as_posix())
        visitor.visit(ast.parse(path.read_text()))
        found.update(visitor.found)
    return found


def test_every_tensor_constructor_in_the_core_names_its_device() -> None:
    """The grep-level rule: no ``torch.zeros(``, ``randn(``, ``arange(``… in models/ without ``device=``,
    except in the commented CPU-only places; an allowance that no longer matches anything is removed."""
    found = _constructors_without_device()
    offending = {key: lines for key, lines in found.items() if key not in CPU_ALLOWED}
    assert not offending, f"tensors created without device= (pass the tensor's device): {offending}"
    stale = set(CPU_ALLOWED) - set(found)
    assert not stale, f"allowances that match no call any more: {stale}"


def _stops_at_host(job: Callable[[], object], where: str) -> None:
    """``job`` ran on meta up to its first read back to the host, and that read is inside ``where``."""
    with pytest.raises((NotImplementedError, RuntimeError), match=HOST_READ) as info:
        job()
    names = [entry.name for entry in info.traceback]
    assert where in names, f"stopped outside {where}: {names}"


@pytest.fixture(scope="module")
def meta_pipe() -> Pipeline:
    pipe = Pipeline.random("tiny", seed=0, device="meta")
    pipe.noise_tolerance = 0.0  # ending an iteration early reads ε̂'s norm on the host
    return pipe


@pytest.mark.parametrize("preset", ["tiny", "cpu", "nwd-tiny"])
def test_networks_and_samplers_run_on_the_pipeline_device(preset: str) -> None:
    """Every sampler, the detail predictor and the inverse pyramid stay on the device (the cpu preset adds the
    Gaussian prior, nwd-tiny the imported architecture); generate stops first at decoding for marching cubes."""
    pipe = Pipeline.random(preset, seed=0, device="meta")
    c = pipe.preset.coarse_size
    for sampler in SAMPLERS:
        coarse = pipe.sample_coarse([1, 2], sampler, 3, eta=1.0)
        assert coarse.device == META and coarse.shape == (2, 1, c, c, c)
    detail = pipe.predict_detail(coarse)
    assert detail is not None and detail.device == META
    p = pipe.preset
    volume = wavelet.reconstruct(coarse / p.coarse_scale, {p.levels - 1: detail}, p.sizes, p.wavelet)
    assert volume.device == META and volume.shape[-1] == p.resolution
    if "encoder" in pipe.nets:
        assert pipe.encode(coarse / p.coarse_scale).device == META
        assert predict_coarse(pipe, "points", np.random.default_rng(0).uniform(-1, 1, (512, 3))).device == META
        image = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
        assert predict_coarse(pipe, "image", image).device == META
    _stops_at_host(lambda: pipe.generate([1], "ddim", 2), "decode")


def test_inversion_runs_on_the_pipeline_device(meta_pipe: Pipeline) -> None:
    """Encoding, both refinements and DDIM inversion run on the device; each stops only where it makes a
    code's numbers, after its last step."""
    pipe = meta_pipe
    sdf = np.clip(np.random.default_rng(0).standard_normal((pipe.preset.resolution,) * 3), -0.1, 0.1)
    coarse = pipe.coarse_of_tsdf(sdf.astype(np.float32))
    z = pipe.encode(coarse)
    assert coarse.device == META and z.device == META
    for refine in (inversion.refine_projections, inversion.refine_latent):
        seen: list[tuple[str, int, int]] = []
        _stops_at_host(lambda r=refine, s=seen: r(pipe, coarse, z, 3, progress=lambda *a: s.append(a)),
                       refine.__name__)
        assert seen[-1] == ("refine", 2, 3)  # all three steps ran
    seen = []
    code = ShapeCode(np.zeros(pipe.preset.generator.latent_dim, np.float32))
    _stops_at_host(lambda: pipe.invert_noise(coarse * pipe.preset.coarse_scale, [code], lambda *a: seen.append(a),
                                             sampling_steps=4, fixed_point=2), "invert_noise")
    assert seen[-1] == ("noise", 4, 4)
    box = export_mesh(trimesh.creation.box(extents=(1.0, 0.6, 0.4)), "glb")
    seen = []
    _stops_at_host(lambda: inversion.invert(pipe, box, steps=3, refine_steps=2, progress=lambda *a: seen.append(a)),
                   "refine_projections")
    assert seen[-1] == ("refine", 1, 2)


@pytest.mark.parametrize("use_noise", [False, True])
def test_manipulation_runs_on_the_pipeline_device(meta_pipe: Pipeline, use_noise: bool) -> None:
    pipe = meta_pipe
    p = pipe.preset
    c = p.coarse_size
    rng = np.random.default_rng(0)
    codes = [ShapeCode(rng.standard_normal(p.generator.latent_dim).astype(np.float32),
                       noise=rng.standard_normal((1, c, c, c)).astype(np.float32) if use_noise else None)
             for _ in range(2)]
    boxes = parse_region([{"min": [-1, -1, -1], "max": [1, 0, 1]}])
    mask = region_mask(boxes, c, p.resolution, p.levels)
    sampler = "ddim" if use_noise else "ddpm"
    for mode in mix.MODES:
        out = mix.mixed_sample(pipe, [0], [5], [codes[0]], [codes[1]], mask, sampler, 6, delta_t=2, harmonize=2,
                               mode=mode, with_donors=True, use_noise=use_noise)
        assert out.device == META and out.shape == (2, 1, c, c, c)
    _stops_at_host(lambda: mix.part_replace(pipe, codes[0], codes[1], boxes, sampler=sampler, steps=4, delta_t=2,
                                            harmonize=1, use_noise=use_noise), "decode")


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("data") / "tiny"
    prepare("synth:chair:4:0", out, resolution=32, levels=2, chunk_size=4)
    return out


def _trainer(role: str, data: Path, out: Path, device: str) -> Trainer:
    return Trainer(TrainConfig(role=role, data=str(data), out=str(out), preset="tiny", encoder=role == "generator",
                               batch_size=4, val_size=2, device=device, precision="fp32"))


@pytest.mark.parametrize("role", ["generator", "detail"])
def test_a_training_step_runs_on_the_device(tiny_data: Path, tmp_path: Path, role: str) -> None:
    """Forward, backward, clipping, Adam and EMA of one step, on the trainer's device throughout."""
    tr = _trainer(role, tiny_data, tmp_path / role, "meta")
    loss = tr.train_step(*tr.share_of_batch(0))
    assert loss.device == META and loss.shape == ()
    for nets in (tr.nets, tr.ema):
        assert all(prm.device == META for net in nets.values() for prm in net.parameters())


@pytest.fixture()
def cpu_draws(monkeypatch: pytest.MonkeyPatch) -> list[torch.Tensor]:
    """Every random draw of the diffusion code, as the CPU made it (before any move to a device)."""
    drawn: list[torch.Tensor] = []
    original = schedule_module.cpu_draws

    def recording(generator, n, draw):  # noqa: ANN001, ANN202 - the recorded function's own signature
        out = original(generator, n, draw)
        assert out.device.type == "cpu"
        drawn.append(out.clone())
        return out

    monkeypatch.setattr(schedule_module, "cpu_draws", recording)
    return drawn


def _draws_on(devices: tuple[str, ...], drawn: list[torch.Tensor], job: Callable[[str], torch.Tensor]
              ) -> dict[str, list[torch.Tensor]]:
    by_device = {}
    for device in devices:
        drawn.clear()
        assert job(device).device.type == device  # placed on the device asked for
        by_device[device] = list(drawn)
    return by_device


def _assert_same(by_device: dict[str, list[torch.Tensor]]) -> None:
    cpu, meta = by_device["cpu"], by_device["meta"]
    assert cpu and len(cpu) == len(meta)
    for a, b in zip(cpu, meta, strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_a_seed_draws_the_same_noise_on_every_device(cpu_draws: list[torch.Tensor], sampler: str) -> None:
    """A seed's coarse volume is the same wherever it is sampled: its x_T and every step's noise are the same
    CPU draws whether the pipeline runs on the CPU or elsewhere (meta places, the CPU gives the values)."""
    pipes = {device: Pipeline.random("tiny", seed=0, device=device) for device in ("cpu", "meta")}
    by_device = _draws_on(("cpu", "meta"), cpu_draws,
                          lambda device: pipes[device].sample_coarse([3, 11], sampler, 4, eta=1.0))
    _assert_same(by_device)
    # x_T (the pipeline's, then the sampler's own draw of it, which keeps later draws the same) and the noise
    # of three ancestral steps (none into the data)
    assert len(by_device["cpu"]) == 5 and torch.equal(by_device["cpu"][0], by_device["cpu"][1])
    torch.testing.assert_close(by_device["cpu"][0], pipes["cpu"].start_noise([3, 11]), rtol=0, atol=0)
    alone = Pipeline.random("tiny", seed=0).start_noise([11])
    torch.testing.assert_close(by_device["meta"][0][1:], alone, rtol=0, atol=0)  # per sample, as before
    # manipulation's processes and refinement's t and ε: the same draws on both devices too
    mask = np.zeros((pipes["cpu"].preset.coarse_size,) * 3, np.float32)
    code = ShapeCode(np.ones(16, np.float32))
    _assert_same(_draws_on(("cpu", "meta"), cpu_draws, lambda device: mix.mixed_sample(
        pipes[device], [3], [4], [code], [None], mask, "ddpm", 4, delta_t=1, harmonize=1)))
    coarse = torch.zeros(1, 1, *(pipes["cpu"].preset.coarse_size,) * 3)
    _assert_same(_draws_on(("cpu", "meta"), cpu_draws, lambda device: schedule_module.training_loss(
        lambda x, t: x, coarse.to(device), pipes[device].schedule, torch.Generator().manual_seed(5))))


def test_a_training_step_draws_the_same_noise_on_every_device(cpu_draws: list[torch.Tensor], tiny_data: Path,
                                                              tmp_path: Path) -> None:
    """A training sample's t, noise and latent dropout come from (seed, step, position) on the CPU."""
    trainers = {device: _trainer("generator", tiny_data, tmp_path / device, device) for device in ("cpu", "meta")}
    by_device = _draws_on(("cpu", "meta"), cpu_draws,
                          lambda device: trainers[device].train_step(*trainers[device].share_of_batch(0)))
    _assert_same(by_device)
    assert [d.shape[0] for d in by_device["cpu"]] == [4, 4, 4]  # t, ε and the dropout draw of 4 samples
