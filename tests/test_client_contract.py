"""The wire contract and SDK pieces that need no server: bounds, error classes, SSE parsing, imports."""

from __future__ import annotations

import subprocess
import sys

import pytest
from pydantic import ValidationError

from wavediff.client import errors
from wavediff.client.contract import (
    ITERATED_INVERSION_STEPS,
    JOB_TYPES,
    MAX_SHAPES,
    SEED_MAX,
    GenerateRequest,
    InterpolateRequest,
    InvertRequest,
    JobInfo,
    JobStatus,
    ModelCard,
    Progress,
    is_model_name,
)
from wavediff.client.sdk import _SSE, Client, _ProgressBar

CARD = ModelCard(name="chair", version="3", preset="cpu", category="chair", resolution=64, levels=2, coarse_size=28,
                 detail_size=40, has_encoder=True, has_detail=True, samplers=["ddpm", "ddim", "dpmsolver"],
                 default_sampler="dpmsolver", sampler_steps={"ddpm": 100, "ddim": 50, "dpmsolver": 20})


def test_generate_bounds() -> None:
    assert GenerateRequest().n == 1
    for bad in ({"n": 0}, {"n": MAX_SHAPES + 1}, {"steps": 0}, {"steps": 1001}, {"seed": -1},
                {"seed": SEED_MAX + 1}, {"sampler": "euler"}, {"format": "fbx"}, {"eta": 2}, {"bogus": 1}):
        with pytest.raises(ValidationError):
            GenerateRequest(**bad)
    for bad in ({"refine_steps": -1}, {"refine_target": "weights"}):
        with pytest.raises(ValidationError):
            InvertRequest(**bad)
    assert InvertRequest().refine_target == "projections"


def test_finalize_fixes_a_random_seed_once() -> None:
    req = GenerateRequest(n=3).finalize()
    assert req.seed is not None and req.finalize().seed == req.seed
    assert req.seeds() == [req.seed, req.seed + 1, req.seed + 2]
    assert GenerateRequest(seed=5).finalize().seed == 5


def test_status_finished() -> None:
    assert {s for s in JobStatus if s.finished} == {JobStatus.succeeded, JobStatus.failed, JobStatus.canceled}


def test_every_job_type_has_an_options_model() -> None:
    assert {"generate", "invert"} <= set(JOB_TYPES)


def test_error_classes_by_type() -> None:
    exc = errors.error_from_body({"error": "bad", "error_type": "mesh_too_large"}, 422)
    assert isinstance(exc, errors.MeshTooLarge) and isinstance(exc, errors.InvalidMesh)
    assert isinstance(exc, errors.WavediffAPIError) and str(exc) == "bad" and exc.status_code == 422
    full = errors.error_from_body({"error": "full", "error_type": "queue_full"}, 429, {"retry-after": "7"})
    assert isinstance(full, errors.QueueFull) and full.retry_after == 7
    odd = errors.error_from_body({"error": "x", "error_type": "from_the_future"}, 418)
    assert type(odd) is errors.WavediffAPIError and odd.error_type == "from_the_future"
    assert errors.error_from_body("<html>oops</html>", 502).error_type == "wavediff_error"


def test_model_error_types_all_have_a_client_class() -> None:
    model_errors = pytest.importorskip("wavediff.models.errors")
    types = {cls.error_type for cls in vars(model_errors).values()
             if isinstance(cls, type) and issubclass(cls, model_errors.WavediffError)}
    assert types - {"wavediff_error"} <= set(errors.ERROR_CLASSES)


def test_model_names_and_their_errors() -> None:
    assert GenerateRequest().model is None and InvertRequest(model="nwd-chair.v2").model == "nwd-chair.v2"
    for bad in ("", "a:b", "-x", ".hidden", "with space", "a/b", "x" * 65):  # names go into Redis keys
        assert not is_model_name(bad)
        with pytest.raises(ValidationError):
            GenerateRequest(model=bad)
    gone = errors.error_from_body({"error": "no", "error_type": "model_not_found"}, 404)
    assert isinstance(gone, errors.ModelNotFound) and isinstance(gone, errors.NotFound) and gone.status_code == 404
    mismatch = errors.error_from_body({"error": "other model", "error_type": "handle_model_mismatch"}, 422)
    assert type(mismatch) is errors.HandleModelMismatch and errors.HandleModelMismatch.status == 422
    required = errors.error_from_body({"error": "name one", "error_type": "model_required"}, 422)
    assert isinstance(required, errors.ModelRequired) and isinstance(required, errors.ValidationFailed)
    info = JobInfo(id="j" * 22, type="generate", status=JobStatus.queued, created_at=0.0, events_url="/e")
    assert info.model is None and info.waiting_for_worker is False


def test_sse_parser() -> None:
    parser, events = _SSE(), []
    lines = ["retry: 1000", "", ": keep-alive", "", "id: 3", "event: progress", 'data: {"a":', "data: 1}", "",
             "event: done", "data: x", ""]
    for line in lines:
        msg = parser.feed(line)
        if msg:
            events.append(msg)
    assert events == [("progress", '{"a":\n1}'), ("done", "x")]


def test_client_validates_before_sending() -> None:
    with Client("http://127.0.0.1:9") as c, pytest.raises(errors.ValidationFailed):
        c.generate(n=MAX_SHAPES + 1)


def test_unreachable_api_is_a_connection_error() -> None:
    with Client("http://127.0.0.1:9", timeout=2) as c, pytest.raises(errors.ConnectionFailed):
        c.health()


def test_client_imports_neither_torch_nor_fastapi() -> None:
    code = ("import sys, client, client.sdk, client.errors, client.contract; "
            "heavy = ('torch', 'fastapi', 'models', 'server', 'worker', 'redis'); "
            "bad = [m for m in heavy if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_card_decides_unset_sampling_once() -> None:
    assert CARD.default_steps == 20
    assert CARD.sampling(GenerateRequest()) == ("dpmsolver", 20)  # the model's default sampler and steps
    assert CARD.sampling(GenerateRequest(sampler="ddpm")) == ("ddpm", 100)  # that sampler's default steps
    assert CARD.sampling(GenerateRequest(sampler="ddim", steps=7)) == ("ddim", 7)
    # Inverted noise needs deterministic DDIM, back in the iterated inversion's own steps; plain: the sampler's.
    assert CARD.sampling(InvertRequest()) == ("ddim", ITERATED_INVERSION_STEPS)
    assert CARD.sampling(InvertRequest(inversion_iters=2)) == ("ddim", ITERATED_INVERSION_STEPS)
    assert CARD.sampling(InvertRequest(inversion_iters=0)) == ("ddim", 50)
    assert CARD.sampling(InvertRequest(steps=12)) == ("ddim", 12)
    assert CARD.sampling(InvertRequest(noise="seed")) == ("ddpm", 100)  # the paper's setting
    assert CARD.sampling(InterpolateRequest(a={"seed": 1}, b={"seed": 2}, alphas=[0.5], steps=9)) == ("ddim", 9)
    assert ModelCard.model_validate_json(CARD.model_dump_json()) == CARD


def test_join_gaps_is_bounded_and_falls_back_to_the_model_s() -> None:
    for bad in (-0.01, 0.11, "0.03"):
        with pytest.raises(ValidationError):
            GenerateRequest(join_gaps=bad)
    card = CARD.model_copy(update={"join_gaps": 0.03})
    assert card.joining(GenerateRequest()) == 0.03
    assert card.joining(GenerateRequest(join_gaps=0)) == 0.0  # the paper's zero level set, one option away
    assert card.joining(InvertRequest(join_gaps=0.05)) == 0.05
    assert CARD.joining(GenerateRequest()) == 0.0  # a card without a default: the zero level set


def test_the_progress_bar_is_silent_when_output_is_not_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    info = JobInfo(id="j" * 22, type="generate", status=JobStatus.running, created_at=0.0, events_url="/e",
                   progress=Progress(stage="sampling", step=3, total=20))
    bar = _ProgressBar(True, info.id)
    for step in range(20):
        bar.update(info.model_copy(update={"progress": Progress(stage="sampling", step=step, total=20)}))
    bar.close()
    assert bar.bar is not None and bar.bar.disable  # captured stderr is not a TTY
    assert capsys.readouterr().err == ""


def test_inversion_refines_by_default_only_from_seed_noise() -> None:
    from wavediff.client.contract import REFINE_STEPS, refine_steps_for

    assert InvertRequest().run_refine_steps() == 0  # own x_T: the encoder's code came back closer, and sooner
    assert InvertRequest(noise="seed").run_refine_steps() == REFINE_STEPS == 400  # the paper's setting
    assert InvertRequest(refine_steps=7).run_refine_steps() == 7
    assert InvertRequest(noise="seed", refine_steps=0).run_refine_steps() == 0
    assert refine_steps_for("inverted", None) == 0 and refine_steps_for("seed", None) == 400
