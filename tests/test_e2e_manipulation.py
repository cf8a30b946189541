"""End to end on real processes (a private redis-server, the API under uvicorn, one worker subprocess on the
tiny random model), through the SDK and plain HTTP: the four manipulation job types on handles of generate
and invert results, seed and inline-mesh sources, bad requests, expired handles and cancellation.
Sampling is kept tiny (4 steps, ΔT 2, one harmonisation round)."""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis

from wavediff.client import Client, Job, JobInfo, JobStatus, mesh_source
from wavediff.client.errors import HandleExpired, HandleNotFound, InvalidRegion, JobCanceled
from wavediff.worker.protocol import Keys

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow
trimesh = pytest.importorskip("trimesh")
np = pytest.importorskip("numpy")

REGION = [{"min": [-1, -1, -1], "max": [1, 0, 1]}]
FAST = {"steps": 4, "delta_t": 2, "harmonize": 1}
WAIT = {"timeout": 120, "progress": False}


@pytest.fixture(scope="module")
def stack(make_stack: Any) -> Any:
    s = make_stack()
    s.add_worker(args=[*s.fast_worker_args, "--formats", "glb"])  # GLB only: the cheap export
    return s


@pytest.fixture(scope="module")
def client(stack: Any) -> Iterator[Client]:
    with Client(stack.url, timeout=30) as c:
        yield c


@pytest.fixture(scope="module")
def generated(client: Client) -> tuple[Job, JobInfo]:
    job = client.generate(n=2, seed=3, steps=4)
    return job, job.wait(**WAIT)


@pytest.fixture(scope="module")
def chair(furniture_dir: Path) -> Path:
    path = furniture_dir / "kenney_chair.glb"
    if not path.is_file():
        pytest.skip(f"{path} is not present")
    return path


@pytest.fixture(scope="module")
def inverted(client: Client, chair: Path) -> tuple[Job, JobInfo]:
    job = client.invert(chair, seed=1, steps=4, refine_steps=3)
    return job, job.wait(**WAIT)


def assert_shapes(job: Job, count: int) -> JobInfo:
    """Succeeded with ``count`` results, each a loadable GLB with faces and a handle of its own."""
    info = job.wait(**WAIT)
    assert info.status is JobStatus.succeeded and len(info.results) == count, info
    for k, result in enumerate(info.results):
        assert result.handle == f"{job.id}.{k}" and result.latent_url
        mesh = trimesh.load(io.BytesIO(job.result(k)), file_type="glb", force="mesh")
        assert len(mesh.faces) > 0 and len(mesh.faces) == result.faces
    assert {"resolve", "sampling", "meshing", "export"} <= set(info.timings), info.timings
    return info


def test_generate_and_invert_results_are_handles(generated: tuple[Job, JobInfo],
                                                 inverted: tuple[Job, JobInfo]) -> None:
    for job, info in (generated, inverted):
        assert [r.handle for r in info.results] == [f"{job.id}.{k}" for k in range(len(info.results))]
    job, info = inverted
    with np.load(io.BytesIO(job.latent(0))) as code:  # the default noise='inverted' stores the shape's x_T
        assert {"z", "offset", "noise"} <= set(code.files) and code["noise"].ndim == 4
    assert info.params["noise"] == "inverted" and info.results[0].chamfer is not None


def test_the_four_types_on_generate_and_invert_handles(client: Client, generated: tuple[Job, JobInfo],
                                                       inverted: tuple[Job, JobInfo]) -> None:
    gen, gen_info = generated
    inv, inv_info = inverted
    # every form of handle the SDK takes: "job.k" strings, a Job (its shape 0), a ResultInfo, a JobInfo
    interp = client.interpolate(gen.handle(0), inv_info.results[0], [0.0, 0.5, 1.0], method="slerp", steps=4)
    replace = client.part_replace(inv, gen.handle(1), REGION, **FAST)
    part_interp = client.part_interpolate(gen, inv.handle(0), REGION, [0.25, 0.75], **FAST)
    regen = client.part_regenerate(gen_info, REGION, n=2, seed=5, **FAST)
    info = assert_shapes(interp, 3)
    assert [r.alpha for r in info.results] == [0.0, 0.5, 1.0]
    assert info.params["a"] == {"handle": gen.handle(0)} and info.params["b"] == {"handle": inv.handle(0)}
    assert_shapes(replace, 1)
    assert [r.alpha for r in assert_shapes(part_interp, 2).results] == [0.25, 0.75]
    assert [r.seed for r in assert_shapes(regen, 2).results] == [5, 6]


def test_seed_and_inline_mesh_sources_then_a_manipulated_shape_as_source(client: Client, chair: Path) -> None:
    # a seed, and the chair's path sent base64 (a short refinement: the default 400 steps is for real use)
    replace = client.part_replace(7, mesh_source(chair, refine_steps=2), REGION, **FAST)
    interp = client.interpolate({"seed": 1}, mesh_source(chair.read_bytes(), refine_steps=1, refine_target="latent"),
                                [0.5], steps=4)
    info = assert_shapes(replace, 1)
    assert info.params["a"] == {"seed": 7}
    assert info.params["b"]["upload"]["file_type"] == "glb"  # the mesh is not in the job hash
    assert assert_shapes(interp, 1).params["b"]["refine_target"] == "latent"
    assert_shapes(client.part_regenerate(replace.handle(0), REGION, **FAST), 1)


@pytest.mark.parametrize("path,body,status,error_type", [
    ("part-replace", {"region": []}, 422, "invalid_region"),
    ("part-replace", {"region": [{"min": [-1, -1, -1], "max": [1, 1, 1.2]}]}, 422, "invalid_region"),
    ("part-replace", {"region": REGION, "a": {"handle": "Z" * 22 + ".0"}}, 404, "handle_not_found"),
    ("part-interpolate", {"region": REGION, "alphas": [0.5, 1.01]}, 422, "validation_error"),
    ("interpolate", {"alphas": [-0.5]}, 422, "validation_error"),
    ("interpolate", {"alphas": [0.5] * 17}, 422, "validation_error"),
    ("part-regenerate", {"region": REGION, "n": 9}, 422, "validation_error"),
    ("part-replace", {"region": REGION, "sampler": "dpmsolver"}, 422, "validation_error"),
    ("interpolate", {"alphas": [0.5], "sampler": "ddpm"}, 422, "validation_error"),  # inverted noise needs ddim
    ("interpolate", {"alphas": [0.5], "noise": "fresh"}, 422, "validation_error"),
])
def test_bad_requests(stack: Any, path: str, body: dict[str, Any], status: int, error_type: str) -> None:
    sources = {"a": {"seed": 1}} if path == "part-regenerate" else {"a": {"seed": 1}, "b": {"seed": 2}}
    resp = httpx.post(f"{stack.url}/v1/{path}", json={**sources, **FAST, **body}, timeout=30)
    assert resp.status_code == status, resp.text
    assert resp.json()["error_type"] == error_type and resp.json()["error"]


def test_sdk_raises_the_typed_errors(client: Client) -> None:
    with pytest.raises(HandleNotFound):
        client.part_replace("Z" * 22 + ".0", 1, REGION, **FAST)
    with pytest.raises(InvalidRegion):  # checked by the SDK before sending
        client.part_regenerate(1, [{"min": [0, 0, 0], "max": [2, 1, 1]}], **FAST)


def test_expired_handles_and_cancel(stack: Any, client: Client, generated: tuple[Job, JobInfo]) -> None:
    r = redis.Redis.from_url(stack.redis.url)
    keys = Keys()
    expired = client.generate(seed=9, steps=1)
    expired.wait(**WAIT)
    r.delete(keys.result(expired.id, 0))  # what --result-ttl does
    with pytest.raises(HandleExpired) as info:
        client.part_replace(expired, 1, REGION, **FAST)
    assert info.value.status_code == 410
    # a handle that expires after submission, while the worker is busy: the job fails as handle_expired
    soon = client.generate(seed=10, steps=1)
    soon.wait(**WAIT)
    long = client.part_regenerate(generated[0], REGION, steps=1000, delta_t=10, harmonize=1)
    stack.wait_until(lambda: (i := long.status()).status is JobStatus.running and i.progress
                     and i.progress.stage == "sampling", 60, "the long manipulation to sample")
    victim = client.part_replace(soon, 2, REGION, **FAST)
    r.delete(keys.result(soon.id, 0))
    assert long.cancel().cancel_requested
    with pytest.raises(JobCanceled):
        long.wait(**WAIT)
    with pytest.raises(HandleExpired):
        victim.wait(**WAIT)
    assert victim.status().error.error_type == "handle_expired"  # type: ignore[union-attr]
