"""Manipulation submissions against the API alone (real private redis-server, no worker): handles are
checked at submit time, inline meshes are bounded, sniffed and moved out of the job's params."""

from __future__ import annotations

import base64
import json
import secrets
import warnings
from collections.abc import Iterator
from typing import Any

import pytest
import redis

from wavediff.server.app import create_app
from wavediff.server.settings import ServerSettings
from wavediff.worker.protocol import Keys
from wavediff.worker.queue import JobQueue, StoredShape

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

pytest_plugins = ["service_fixtures"]

OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
BOX = {"min": [-1, -1, -1], "max": [1, 0, 1]}
FAST = {"steps": 4, "delta_t": 2, "harmonize": 1}


@pytest.fixture
def api(redis_server: Any) -> Iterator[tuple[TestClient, JobQueue]]:
    """The API on a fresh namespace, and a JobQueue to play the worker's part by hand."""
    settings = ServerSettings(redis_url=redis_server.url, namespace=f"m{secrets.token_hex(4)}", max_upload_mb=0.01)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        q = JobQueue(redis.Redis.from_url(redis_server.url), Keys(settings.namespace))
        q.ensure_group()
        yield client, q


def assert_error(resp: Any, status: int, error_type: str) -> None:
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"error", "error_type"} and body["error_type"] == error_type and body["error"], body


def _finished_job(c: TestClient, q: JobQueue, latent: bytes | None = b"npy", n: int = 1) -> str:
    """A generate job run 'by the worker': n results, each with ``latent`` (None: no latent)."""
    job_id = c.post("/v1/generate", json={"n": n, "seed": 1}).json()["job_id"]
    d = next(d for d in q.read("w", 64, 100) if d.job_id == job_id)  # (earlier submissions stay pending)
    q.start(d, "w", 3)
    q.finish(d, "w", [StoredShape({"glb": b"glTF"}, latent, {"seed": 1 + k}) for k in range(n)],
             timings={}, batch_size=n, result_ttl=60, job_ttl=60)
    return job_id


def _replace(c: TestClient, a: Any, b: Any = None, **extra: Any) -> Any:
    body = {"a": a, "b": b or {"seed": 2}, "region": [BOX], **FAST, **extra}
    return c.post("/v1/part-replace", json=body)


def test_handles_are_checked_at_submission(api: tuple[TestClient, JobQueue]) -> None:
    c, q = api
    job_id = _finished_job(c, q, n=2)
    results = c.get(f"/v1/jobs/{job_id}").json()["results"]
    assert [r["handle"] for r in results] == [f"{job_id}.0", f"{job_id}.1"]
    ok = _replace(c, {"handle": f"{job_id}.1"}, {"handle": f"{job_id}.0"})
    assert ok.status_code == 202, ok.text
    assert c.get(ok.json()["status_url"]).json()["params"]["a"] == {"handle": f"{job_id}.1"}
    assert_error(_replace(c, {"handle": "Z" * 22 + ".0"}), 404, "handle_not_found")
    assert_error(_replace(c, {"handle": f"{job_id}.2"}), 404, "handle_not_found")
    assert_error(_replace(c, {"seed": 1}, {"handle": "not a handle"}), 422, "validation_error")
    no_latent = _finished_job(c, q, latent=None)
    assert c.get(f"/v1/jobs/{no_latent}").json()["results"][0]["handle"] is None
    assert_error(_replace(c, {"handle": f"{no_latent}.0"}), 422, "handle_without_latent")
    queued = c.post("/v1/generate", json={"seed": 1}).json()["job_id"]
    assert_error(_replace(c, {"handle": f"{queued}.0"}), 409, "handle_not_ready")
    c.delete(f"/v1/jobs/{queued}")
    assert_error(_replace(c, {"handle": f"{queued}.0"}), 404, "handle_not_found")
    q.redis.delete(q.keys.result(job_id, 1))  # what the result TTL does
    assert_error(_replace(c, {"handle": f"{job_id}.1"}), 410, "handle_expired")
    assert_error(c.post("/v1/interpolate", json={"a": {"seed": 1}, "b": {"handle": f"{job_id}.1"},
                                                 "alphas": [0.5]}), 410, "handle_expired")


def test_inline_meshes_are_bounded_sniffed_and_stored_apart(api: tuple[TestClient, JobQueue]) -> None:
    c, q = api
    mesh = {"mesh": base64.b64encode(OBJ).decode(), "refine_steps": 2}
    ok = c.post("/v1/interpolate", json={"a": mesh, "b": mesh, "alphas": [0, 1], "steps": 4})
    assert ok.status_code == 202, ok.text
    job_id = ok.json()["job_id"]
    params = c.get(f"/v1/jobs/{job_id}").json()["params"]
    ref = {"upload": {"offset": 0, "size": len(OBJ), "file_type": "obj"}, "refine_steps": 2,
           "refine_target": "projections", "up": "+y"}
    assert params["a"] == params["b"] == ref and isinstance(params["seed"], int)
    assert q.payload(job_id) == OBJ  # the same mesh twice is stored once, outside the job hash
    wrapped = base64.encodebytes(OBJ).decode()  # line-wrapped base64 is fine
    assert _replace(c, {"mesh": wrapped}).status_code == 202
    junk = {"mesh": base64.b64encode(b"\x00\x01garbage" * 10).decode()}
    assert_error(_replace(c, junk), 415, "unsupported_media_type")
    assert_error(_replace(c, {"mesh": "not base64!"}), 422, "validation_error")
    big = {"mesh": base64.b64encode(OBJ + b"# padding\n" * 2000).decode()}  # 20 KiB > the 10 KiB limit
    assert_error(_replace(c, big), 413, "payload_too_large")
    huge = {"mesh": "A" * 200_000}  # refused from Content-Length alone
    assert_error(_replace(c, huge, huge), 413, "payload_too_large")
    forged = {"upload": {"offset": 0, "size": 10, "file_type": "obj"}}
    assert_error(_replace(c, forged), 422, "validation_error")


@pytest.mark.parametrize("path,body,error_type", [
    ("part-replace", {"region": []}, "invalid_region"),
    ("part-replace", {"region": [{"min": [0, 0, 0], "max": [0, 1, 1]}]}, "invalid_region"),
    ("part-replace", {"region": [{"min": [-1.5, 0, 0], "max": [0, 1, 1]}]}, "invalid_region"),
    ("part-interpolate", {"region": [{"min": [0, 0], "max": [1, 1]}], "alphas": [0.5]}, "invalid_region"),
    ("part-regenerate", {"region": [BOX] * 9}, "invalid_region"),
    ("interpolate", {"alphas": [1.5]}, "validation_error"),
    ("interpolate", {"alphas": [0.1] * 17}, "validation_error"),
    ("part-regenerate", {"region": [BOX], "n": 9}, "validation_error"),
    ("part-replace", {"region": [BOX], "sampler": "dpmsolver"}, "validation_error"),
    ("interpolate", {"alphas": [0.5], "sampler": "dpmsolver"}, "validation_error"),
    ("part-replace", {"region": [BOX], "a": {"nope": 1}}, "validation_error"),
])
def test_bad_requests(api: tuple[TestClient, JobQueue], path: str, body: dict[str, Any], error_type: str) -> None:
    c, _ = api
    sources = {"a": {"seed": 1}} if path == "part-regenerate" else {"a": {"seed": 1}, "b": {"seed": 2}}
    assert_error(c.post(f"/v1/{path}", json={**sources, **FAST, **body}), 422, error_type)


def test_nan_missing_body_and_openapi(api: tuple[TestClient, JobQueue]) -> None:
    c, _ = api
    raw = '{"a": {"seed": 1}, "region": [{"min": [NaN, 0, 0], "max": [1, 1, 1]}], "steps": 4, "delta_t": 2}'
    resp = c.post("/v1/part-regenerate", content=raw, headers={"content-type": "application/json"})
    assert_error(resp, 422, "invalid_region")
    assert_error(c.post("/v1/part-regenerate"), 422, "validation_error")
    assert_error(c.post("/v1/part-regenerate", content="null", headers={"content-type": "application/json"}),
                 422, "validation_error")
    paths = c.get("/openapi.json").json()["paths"]
    assert {"/v1/interpolate", "/v1/part-replace", "/v1/part-interpolate", "/v1/part-regenerate"} <= set(paths)
    assert json.dumps(paths["/v1/part-replace"]).count("handle_expired") == 1
