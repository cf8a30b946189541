"""The manipulation wire contract without a server: sources, region checks, bounds, SDK argument handling."""

from __future__ import annotations

import base64
import inspect
import math
from typing import Any

import pytest
from pydantic import ValidationError

from wavediff.client import errors
from wavediff.client.contract import (
    JOB_TYPES,
    MANIPULATION_JOB_TYPES,
    HandleSource,
    InterpolateRequest,
    InvertRequest,
    MeshSource,
    PartInterpolateRequest,
    PartRegenerateRequest,
    PartReplaceRequest,
    SeedSource,
    StoredMeshSource,
    check_region,
    parse_handle,
)
from wavediff.client.sdk import AsyncClient, Client, Job, _manipulation, mesh_source, source
from wavediff.server.errors import validation_error_type

HANDLE = "A" * 22 + ".1"
BOX = {"min": [-1, -1, -1], "max": [1, 0, 1]}
FAST = {"steps": 4, "delta_t": 2, "harmonize": 1}


def _error_types(exc: ValidationError) -> set[str]:
    return {e["type"] for e in exc.errors()}


def test_the_four_types_are_registered() -> None:
    names = {"interpolate", "part-replace", "part-interpolate", "part-regenerate"}
    assert names == MANIPULATION_JOB_TYPES and names <= set(JOB_TYPES)


def test_sources_are_told_apart_by_their_key() -> None:
    r = PartReplaceRequest(a={"handle": HANDLE}, b={"seed": 3}, region=[BOX], **FAST)
    assert isinstance(r.a, HandleSource) and isinstance(r.b, SeedSource)
    m = InterpolateRequest(a={"mesh": "dg==", "refine_steps": 5}, b={"upload": {"offset": 0, "size": 9,
                                                                                 "file_type": "obj"}}, alphas=[0.5])
    assert isinstance(m.a, MeshSource) and m.a.refine_steps == 5 and isinstance(m.b, StoredMeshSource)
    assert r.handles() == [HANDLE] and m.handles() == []
    again = PartReplaceRequest.model_validate(r.model_dump(mode="json"))  # what the worker reads back
    assert again == r
    for bad in ({"foo": 1}, {"seed": -1}, {"seed": 1, "x": 2}, {"handle": "no-dot"}, {"handle": "short.0"},
                {"mesh": ""}, {"mesh": "dg==", "refine_steps": 1001}, 7, "AAAAAAAAAA.0"):
        with pytest.raises(ValidationError):
            InterpolateRequest(a=bad, b={"seed": 1}, alphas=[0.5])
    with pytest.raises(ValidationError) as info:
        InterpolateRequest(a={"nothing": 1}, b={"seed": 1}, alphas=[0.5])
    assert _error_types(info.value) == {"invalid_source"}


def test_handles_parse() -> None:
    assert parse_handle(HANDLE) == ("A" * 22, 1)
    assert parse_handle("abc-_DEF12.0") == ("abc-_DEF12", 0)
    for bad in ("A" * 22, "A" * 22 + ".01", "A" * 22 + ".-1", "A" * 7 + ".0", "A" * 22 + ".1000"):
        with pytest.raises(ValueError):
            parse_handle(bad)


@pytest.mark.parametrize("region", [
    [],  # no box
    [{"min": [0, 0, 0], "max": [0, 1, 1]}],  # empty on x
    [{"min": [0.5, 0, 0], "max": [0.2, 1, 1]}],  # min > max
    [{"min": [-2, 0, 0], "max": [0, 1, 1]}],  # outside the frame
    [{"min": [0, 0, 0], "max": [1, 1, 1.5]}],
    [{"min": [0, 0], "max": [1, 1]}],  # arity
    [{"min": [0, 0, 0, 0], "max": [1, 1, 1, 1]}],
    [{"min": [math.nan, 0, 0], "max": [1, 1, 1]}],  # NaN
    [{"min": [0, 0, 0], "max": [math.inf, 1, 1]}],
    [{"min": ["a", 0, 0], "max": [1, 1, 1]}],
    [{"min": [True, 0, 0], "max": [1, 1, 1]}],
    [{"min": [0, 0, 0]}],  # missing corner
    [{"min": [0, 0, 0], "max": [1, 1, 1], "colour": "red"}],
    [BOX] * 9,  # too many boxes
    BOX,  # a box, not a list of boxes
    "everything",
])
def test_bad_regions_are_invalid_region(region: Any) -> None:
    with pytest.raises(ValidationError) as info:
        PartRegenerateRequest(a={"seed": 1}, region=region, **FAST)
    assert _error_types(info.value) == {"invalid_region"}
    assert validation_error_type(info.value.errors()) == "invalid_region"  # what the API answers
    if not isinstance(region, dict):  # (the SDK takes one box for a one-box region)
        with pytest.raises(errors.InvalidRegion):  # the SDK checks before sending
            _manipulation("part-regenerate", a=1, region=region, **FAST)


def test_good_regions_are_normalised() -> None:
    boxes = check_region([{"min": [-1, -1, -1], "max": [1, 1, 1]}, {"min": (0, 0.5, -0.25), "max": [0.5, 1, 0]}])
    assert boxes[1] == {"min": (0.0, 0.5, -0.25), "max": (0.5, 1.0, 0.0)}
    r = PartReplaceRequest(a={"seed": 1}, b={"seed": 2}, region=[BOX] * 8, **FAST)
    assert r.model_dump(mode="json")["region"][0] == {"min": [-1.0, -1.0, -1.0], "max": [1.0, 0.0, 1.0]}


@pytest.mark.parametrize("model,options", [
    (InterpolateRequest, {"alphas": [1.5]}),
    (InterpolateRequest, {"alphas": [-0.1]}),
    (InterpolateRequest, {"alphas": [math.nan]}),
    (InterpolateRequest, {"alphas": []}),
    (InterpolateRequest, {"alphas": [0.5] * 17}),  # too many outputs
    (InterpolateRequest, {"alphas": [0.5], "method": "cubic"}),
    (InterpolateRequest, {"alphas": [0.5], "sampler": "dpmsolver"}),
    (PartInterpolateRequest, {"alphas": [0.5], "region": [BOX], "sampler": "dpmsolver"}),
    (PartInterpolateRequest, {"alphas": [2.0], "region": [BOX]}),
    (PartRegenerateRequest, {"n": 9, "region": [BOX]}),
    (PartRegenerateRequest, {"n": 0, "region": [BOX]}),
    (PartReplaceRequest, {"region": [BOX], "margin": 0.6}),
    (PartReplaceRequest, {"region": [BOX], "mode": "blend"}),
    (PartReplaceRequest, {"region": [BOX], "delta_t": 0}),
    (PartReplaceRequest, {"region": [BOX], "harmonize": 51}),
    (PartReplaceRequest, {"region": [BOX], "steps": 4}),  # delta_t 10 >= steps: never combined
    (PartReplaceRequest, {"region": [BOX], "seed": -1}),
    (PartReplaceRequest, {"region": [BOX], "bogus": 1}),
])
def test_bounds_are_validation_errors(model: Any, options: dict[str, Any]) -> None:
    sources = {"a": {"seed": 1}} if model is PartRegenerateRequest else {"a": {"seed": 1}, "b": {"seed": 2}}
    with pytest.raises(ValidationError) as info:
        model(**sources, **options)
    assert validation_error_type(info.value.errors()) == "validation_error"


def test_defaults_sizes_and_seed() -> None:
    r = PartRegenerateRequest(a={"seed": 1}, region=[BOX])
    assert (r.n, r.mode, r.delta_t, r.harmonize, r.margin, r.noise) == (1, "full", 10, 10, 0.0, "inverted")
    assert r.sampler is None and r.run_sampler() == "ddim"
    assert PartRegenerateRequest(a={"seed": 1}, region=[BOX], noise="seed").run_sampler() == "ddpm"
    assert PartRegenerateRequest(a={"seed": 1}, region=[BOX], n=3).shapes() == 3
    assert InterpolateRequest(a={"seed": 1}, b={"seed": 2}, alphas=[0, 0.5, 1]).shapes() == 3
    assert PartReplaceRequest(a={"seed": 1}, b={"seed": 2}, region=[BOX], mode="direct", steps=2).shapes() == 1
    fixed = PartReplaceRequest(a={"seed": 1}, b={"seed": 2}, region=[BOX]).finalize()
    assert fixed.seed is not None and fixed.finalize().seed == fixed.seed


@pytest.mark.parametrize("model", [InvertRequest, InterpolateRequest])
def test_inverted_noise_refuses_a_stochastic_sampler(model: Any) -> None:
    """x_T from DDIM inversion only comes back under deterministic DDIM: ddpm with it is a 422, not a
    silently different sampler."""
    sources = {} if model is InvertRequest else {"a": {"seed": 1}, "b": {"seed": 2}, "alphas": [0.5]}
    with pytest.raises(ValidationError, match="deterministic sampler"):
        model(**sources, sampler="ddpm")
    assert model(**sources, sampler="ddpm", noise="seed").run_sampler() == "ddpm"
    assert model(**sources, sampler="ddim").run_sampler() == "ddim"
    with pytest.raises(ValidationError):
        model(**sources, noise="fresh")


def test_sdk_source_arguments(tmp_path: Any) -> None:
    with Client("http://127.0.0.1:9") as c:
        job = Job(c, "B" * 22)
        assert source(job) == {"handle": "B" * 22 + ".0"} and job.handle(3) == "B" * 22 + ".3"
    assert source(HANDLE) == {"handle": HANDLE}
    assert source(7) == {"seed": 7} and source({"seed": 8}) == {"seed": 8}
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    path = tmp_path / "tri.obj"
    path.write_bytes(obj)
    # refine_steps unset: the job's noise decides in the worker (0 from own x_T, 400 from seed noise)
    assert source(obj) == source(path) == source(str(path)) == {"mesh": base64.b64encode(obj).decode(),
                                                                 "refine_target": "projections", "up": "+y"}
    assert mesh_source(obj, refine_steps=3)["refine_steps"] == 3 and mesh_source(obj, up="+z")["up"] == "+z"
    assert mesh_source(obj, refine_target="latent")["refine_target"] == "latent"
    with pytest.raises(errors.ValidationFailed):
        source(1.5)
    with pytest.raises(errors.ValidationFailed):
        source(True)
    options = _manipulation("interpolate", a=3, b=HANDLE, alphas=(0, 0.5), steps=4)
    assert options.model_dump(mode="json", exclude_none=True)["a"] == {"seed": 3}
    with pytest.raises(errors.ValidationFailed):
        _manipulation("interpolate", a=3, b=HANDLE, alphas=[1.5])


def test_both_clients_have_the_four_methods() -> None:
    for name in ("interpolate", "part_replace", "part_interpolate", "part_regenerate"):
        sync, coro = getattr(Client, name), getattr(AsyncClient, name)
        assert inspect.iscoroutinefunction(coro) and not inspect.iscoroutinefunction(sync)
        assert inspect.signature(sync).parameters.keys() == inspect.signature(coro).parameters.keys()


def test_new_error_classes() -> None:
    cases = {"handle_not_found": (errors.HandleNotFound, 404), "handle_expired": (errors.HandleExpired, 410),
             "handle_not_ready": (errors.HandleNotReady, 409), "invalid_region": (errors.InvalidRegion, 422),
             "handle_without_latent": (errors.HandleWithoutLatent, 422)}
    for error_type, (cls, status) in cases.items():
        exc = errors.error_from_body({"error": "x", "error_type": error_type}, status)
        assert type(exc) is cls and cls.status == status
    assert issubclass(errors.HandleExpired, errors.ResultExpired) and issubclass(errors.HandleNotFound, errors.NotFound)
