"""Job runners on the real tiny model, in-process: batching keeps each seed's shape, errors keep their type.

"Identical" is up to float32 rounding: oneDNN's convolution kernels block the batch dimension, so the
network's output for one sample differs from the batched one by ~1e-7 relative; the marching-cubes
topology is the same and vertices agree to ~1e-6 in the normalised [-1, 1] frame.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from wavediff.client.contract import JOB_TYPES, GenerateRequest
from wavediff.worker.runner import RUNNERS, JobInput, RunOptions, describe_error, run_generate

pipeline = pytest.importorskip("wavediff.models.inference.pipeline")
trimesh = pytest.importorskip("trimesh")


@pytest.fixture(scope="module")
def pipe() -> object:
    return pipeline.Pipeline.random("tiny", seed=0)


def _job(job_id: str, **options: object) -> JobInput:
    return JobInput(job_id, GenerateRequest(steps=2, **options), {})


VERTEX_ATOL = 1e-5


def _mesh(glb: bytes) -> object:
    return trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh")


def assert_same_shape(glb_a: bytes, glb_b: bytes) -> None:
    a, b = _mesh(glb_a), _mesh(glb_b)
    np.testing.assert_array_equal(a.faces, b.faces)  # type: ignore[attr-defined]
    np.testing.assert_allclose(a.vertices, b.vertices, rtol=0, atol=VERTEX_ATOL)  # type: ignore[attr-defined]


def test_every_job_type_has_a_runner() -> None:
    assert set(RUNNERS) == set(JOB_TYPES)


def test_describe_error_keeps_the_models_error_type() -> None:
    errors = pytest.importorskip("wavediff.models.errors")
    assert describe_error(errors.MeshTooLarge("3M faces")) == ("mesh_too_large", "3M faces")
    assert describe_error(errors.Canceled("stop"))[0] == "canceled"
    error_type, message = describe_error(ValueError("boom /srv/secret/path"))
    assert error_type == "internal_error"
    assert "boom" not in message and "ValueError" not in message and "log" in message  # the class goes to the log


def test_a_seed_gives_the_same_shape_alone_or_in_a_batch(pipe: object) -> None:
    steps: list[tuple[str, int, int]] = []
    options = RunOptions(max_batch=8, formats=("glb",))
    (alone,) = run_generate(pipe, [_job("a", seed=7)], lambda *s: steps.append(s), options)  # type: ignore[arg-type]
    batch = run_generate(pipe, [_job("c", seed=6, n=2), _job("d", seed=11)],  # type: ignore[arg-type]
                         lambda *s: None, options)
    assert [s.meta["seed"] for s in batch[0].shapes] == [6, 7]
    same = batch[0].shapes[1].files["glb"]
    assert_same_shape(same, alone.shapes[0].files["glb"])
    assert len(_mesh(batch[1].shapes[0].files["glb"]).faces) != len(_mesh(same).faces)  # type: ignore[attr-defined]
    assert ("sampling", 2, 2) in steps or any(stage == "meshing" for stage, _, _ in steps)
    # a job bigger than max_batch is sampled in chunks, with the same result
    (chunked,) = run_generate(pipe, [_job("e", seed=6, n=2)], lambda *s: None,  # type: ignore[arg-type]
                              RunOptions(max_batch=1, formats=("glb", "obj")))
    assert_same_shape(chunked.shapes[1].files["glb"], same)
    assert list(chunked.shapes[0].files) == ["glb", "obj"]


def test_an_invert_job_converts_its_upload_with_the_model_s_interior(pipe: object, monkeypatch) -> None:
    from wavediff.client.contract import InvertRequest
    from wavediff.models.errors import InvalidMesh
    from wavediff.worker.runner import run_invert

    seen: list[object] = []

    def volume(*args: object, **kwargs: object) -> object:
        seen.append(kwargs.get("interior"))
        raise InvalidMesh("recorded")

    options = RunOptions(mesh_volume=volume)
    job = JobInput("i", InvertRequest(), {"file_type": "obj"}, payload=b"o")
    for interior in ("faces", "visible"):
        monkeypatch.setattr(pipe, "preset", pipe.preset.with_(upload_interior=interior))  # type: ignore[attr-defined]
        with pytest.raises(InvalidMesh):
            run_invert(pipe, [job], lambda *s: None, options)  # type: ignore[arg-type]
    assert seen == ["faces", "visible"]
    with pytest.raises(ValueError, match="upload_interior"):
        pipe.preset.with_(upload_interior="hull")  # type: ignore[attr-defined]


def test_an_invert_job_hands_its_mesh_upsample_to_the_inversion(pipe: object, monkeypatch) -> None:
    from wavediff.client.contract import InvertRequest
    from wavediff.models.errors import InvalidMesh
    from wavediff.models.inference import inversion
    from wavediff.worker.runner import run_invert

    seen: list[object] = []

    def invert(*args: object, **kwargs: object) -> object:
        seen.append(kwargs.get("mesh_upsample"))
        raise InvalidMesh("recorded")

    monkeypatch.setattr(inversion, "invert", invert)
    options = RunOptions(mesh_volume=lambda *a, **k: object())
    for asked in (None, 1, 3):
        job = JobInput("i", InvertRequest(mesh_upsample=asked), {"file_type": "obj"}, payload=b"o")
        with pytest.raises(InvalidMesh):
            run_invert(pipe, [job], lambda *s: None, options)  # type: ignore[arg-type]
    assert seen == [None, 1, 3]  # None: the model's invert_mesh_upsample, decided by invert


def test_progress_returning_false_cancels(pipe: object) -> None:
    errors = pytest.importorskip("wavediff.models.errors")
    with pytest.raises(errors.Canceled):
        run_generate(pipe, [_job("x", seed=1)], lambda *s: False, RunOptions())  # type: ignore[arg-type]


def test_a_job_s_join_gaps_applies_to_its_meshes_only(pipe: object) -> None:
    from wavediff.worker.runner import _generate_key

    card = pipe.card  # type: ignore[attr-defined]
    assert card.join_gaps == 0.0  # the tiny preset keeps the paper's zero level set
    assert _generate_key(GenerateRequest(join_gaps=0.03), card) != _generate_key(GenerateRequest(), card)
    assert _generate_key(GenerateRequest(join_gaps=0.0), card) == _generate_key(GenerateRequest(), card)
    with pipe.joining(0.05):  # type: ignore[attr-defined]
        assert pipe.join_gaps == 0.05  # type: ignore[attr-defined]
        with pytest.raises(RuntimeError), pipe.joining(None):  # type: ignore[attr-defined]
            assert pipe.join_gaps == 0.0  # type: ignore[attr-defined]  # None: the model's own
            raise RuntimeError("a failing job")
        assert pipe.join_gaps == 0.05  # type: ignore[attr-defined]  # restored after a failure too
    assert pipe.join_gaps == 0.0  # type: ignore[attr-defined]
