"""The manipulation runners in-process on the tiny random model: every type, sources, stages, failures."""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import pytest

from wavediff.client.contract import JOB_TYPES, StoredMeshSource, UploadRef
from wavediff.worker.manipulate import source_code
from wavediff.worker.runner import RUNNERS, JobInput, RunOptions, describe_error, run_manipulation

pipeline = pytest.importorskip("wavediff.models.inference.pipeline")
inversion = pytest.importorskip("wavediff.models.inference.inversion")
trimesh = pytest.importorskip("trimesh")
model_errors = pytest.importorskip("wavediff.models.errors")

BOX = [{"min": [-1, -1, -1], "max": [1, 0, 1]}]
FAST = {"steps": 4, "delta_t": 2, "harmonize": 1, "seed": 3}
OPTIONS = RunOptions(max_batch=8, formats=("glb",))
HA, HB = "A" * 22 + ".0", "B" * 22 + ".0"


@pytest.fixture(scope="module")
def pipe() -> Any:
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a worker runs (--threads 1); the tiny model gains nothing from more
    yield pipeline.Pipeline.random("tiny", seed=0)
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def latents(pipe: Any) -> dict[str, bytes | None]:
    """Two stored handles, as a generate job leaves them in Redis."""
    out = {}
    for handle, shape in zip((HA, HB), pipe.generate([1, 2], steps=2), strict=True):
        out[handle] = shape.code.to_bytes()
    return out


def _run(pipe: Any, job_type: str, latents: dict[str, bytes | None], payload: bytes | None = None,
         progress: Any = None, options: RunOptions = OPTIONS, **fields: Any) -> Any:
    request = JOB_TYPES[job_type].model_validate(fields)
    job = JobInput("j", request, {}, payload, {h: latents.get(h) for h in request.handles()})
    return run_manipulation(pipe, [job], progress or (lambda *s: None), options)[0]


def test_every_manipulation_type_has_a_runner() -> None:
    assert all(RUNNERS[name].run is run_manipulation and RUNNERS[name].uses_upload
               for name in ("interpolate", "part-replace", "part-interpolate", "part-regenerate"))


def test_the_four_types_on_handles_and_seeds(pipe: Any, latents: dict[str, bytes | None]) -> None:
    seen: list[tuple[str, int, int]] = []
    out = _run(pipe, "interpolate", latents, progress=lambda *s: seen.append(s), a={"handle": HA},
               b={"seed": 5}, alphas=[0.0, 1.0], method="slerp", steps=4, seed=3)
    assert [s.meta["alpha"] for s in out.shapes] == [0.0, 1.0] and [s.meta["seed"] for s in out.shapes] == [3, 3]
    stages = [s for s, _, _ in seen]
    assert stages[0] == "resolve" and {"resolve", "sampling", "detail", "meshing"} <= set(stages)
    assert {"resolve", "sampling", "detail", "meshing", "export"} <= set(out.timings)
    runs = {"part-replace": ({"a": {"handle": HA}, "b": {"handle": HB}, "donor_seed": 4}, 1),
            "part-interpolate": ({"a": {"handle": HA}, "b": {"handle": HB}, "alphas": [0.5]}, 1),
            "part-regenerate": ({"a": {"handle": HA}, "n": 2}, 2)}
    for job_type, (fields, count) in runs.items():
        shapes = _run(pipe, job_type, latents, region=BOX, **fields, **FAST).shapes
        assert len(shapes) == count, job_type
        for s in shapes:
            mesh = trimesh.load(io.BytesIO(s.files["glb"]), file_type="glb", force="mesh")
            assert len(mesh.faces) > 0 and s.meta["faces"] == len(mesh.faces)
            assert np.load(io.BytesIO(s.latent))["z"].shape == (16,)  # every output is a handle
    assert [s.meta["seed"] for s in _run(pipe, "part-regenerate", latents, a={"handle": HA}, region=BOX, n=2,
                                         **FAST).shapes] == [3, 4]


def test_chunks_of_max_batch_give_the_same_shapes(pipe: Any, latents: dict[str, bytes | None]) -> None:
    fields = {"a": {"handle": HA}, "region": BOX, "n": 2, **FAST}
    whole = _run(pipe, "part-regenerate", latents, **fields).shapes
    chunked = _run(pipe, "part-regenerate", latents, options=RunOptions(max_batch=2, formats=("glb",)),
                   **fields).shapes
    for x, y in zip(whole, chunked, strict=True):
        a, b = (trimesh.load(io.BytesIO(s.files["glb"]), file_type="glb", force="mesh") for s in (x, y))
        np.testing.assert_array_equal(a.faces, b.faces)
        np.testing.assert_allclose(a.vertices, b.vertices, rtol=0, atol=1e-5)


def test_an_inline_mesh_is_encoded_as_invert_encodes_it(pipe: Any) -> None:
    data = trimesh.creation.box(extents=(1.0, 0.6, 0.8)).export(file_type="obj").encode()
    request = JOB_TYPES["part-regenerate"].model_validate({"a": {"upload": {"offset": 3, "size": len(data),
                                                                            "file_type": "obj"}, "refine_steps": 2},
                                                           "region": BOX, **FAST})
    code = source_code(pipe, "a", request.a, request, 4, {}, b"xyz" + data, lambda *s: None)
    expected = inversion.invert(pipe, data, file_type="obj", seed=3, steps=1, refine_steps=2).code
    np.testing.assert_allclose(code.z, expected.z, rtol=0, atol=1e-6)
    np.testing.assert_allclose(code.offset, expected.offset, rtol=0, atol=1e-6)
    missing = StoredMeshSource(upload=UploadRef(offset=0, size=len(data), file_type="obj"))
    with pytest.raises(model_errors.InvalidMesh, match="missing"):
        source_code(pipe, "a", missing, request, 4, {}, None, lambda *s: None)


def test_failures_keep_their_error_type(pipe: Any, latents: dict[str, bytes | None]) -> None:
    gone = {HA: None}  # the result expired between submission and the run
    with pytest.raises(Exception) as info:
        _run(pipe, "part-replace", gone, a={"handle": HA}, b={"seed": 1}, region=BOX, **FAST)
    assert describe_error(info.value)[0] == "handle_expired"
    with pytest.raises(model_errors.Canceled):
        _run(pipe, "part-regenerate", latents, progress=lambda stage, *_: stage != "sampling",
             a={"handle": HA}, region=BOX, **FAST)
    with pytest.raises(model_errors.InvalidRequest, match="delta_t"):  # the model's ddpm default (10) <= delta_t
        _run(pipe, "part-replace", latents, a={"handle": HA}, b={"handle": HB}, region=BOX, delta_t=10,
             noise="seed")
    tiny_box = [{"min": [0.0, 0.0, 0.0], "max": [0.01, 0.01, 0.01]}]
    with pytest.raises(model_errors.InvalidRegion, match="no coarse voxel"):
        _run(pipe, "part-regenerate", latents, a={"handle": HA}, region=tiny_box, **FAST)


def test_a_handle_from_another_model_or_unreadable_is_refused(pipe: Any) -> None:
    buf = io.BytesIO()
    np.save(buf, np.zeros(8, np.float32))  # an 8-dimensional latent: not this model's 16
    for stored, match in ((buf.getvalue(), "another model"), (b"junk", "no readable shape code")):
        with pytest.raises(model_errors.InvalidRequest, match=match):
            _run(pipe, "part-regenerate", {HA: stored}, a={"handle": HA}, region=BOX, **FAST)
