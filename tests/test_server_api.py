"""The API without any worker, on a real private redis-server: status codes and error bodies."""

from __future__ import annotations

import subprocess
import sys
import warnings
from typing import Any

import pytest
import redis

from wavediff.client.contract import JOB_TYPES
from wavediff.server.embedded import free_port
from wavediff.worker.protocol import Keys
from wavediff.worker.queue import JobQueue, StoredShape

with warnings.catch_warnings():  # starlette's note about httpx versions is not ours to fix
    warnings.simplefilter("ignore")

pytest_plugins = ["service_fixtures"]

OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def assert_error(resp: Any, status: int, error_type: str) -> dict[str, str]:
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"error", "error_type"} and body["error_type"] == error_type, body
    assert body["error"]
    return body


def test_generate_then_status_then_cancel(make_client: Any) -> None:
    c = make_client()
    resp = c.post("/v1/generate", json={"n": 2, "seed": 3, "steps": 4})
    assert resp.status_code == 202
    body = resp.json()
    job_id = body["job_id"]
    assert len(job_id) >= 22 and body["status_url"] == f"/v1/jobs/{job_id}" == resp.headers["location"]
    info = c.get(body["status_url"]).json()
    assert info["status"] == "queued" and info["queue_position"] == 0 and info["params"]["seed"] == 3
    assert_error(c.get(f"/v1/jobs/{job_id}/result"), 409, "job_not_ready")
    canceled = c.delete(f"/v1/jobs/{job_id}")
    assert canceled.status_code == 200 and canceled.json()["status"] == "canceled"
    assert_error(c.delete(f"/v1/jobs/{job_id}"), 409, "job_finished")
    assert_error(c.get(f"/v1/jobs/{job_id}/results/0"), 409, "job_not_succeeded")
    events = c.get(f"/v1/jobs/{job_id}/events").text
    assert "event: done" in events and '"status":"canceled"' in events


def test_results_download_then_expire_as_410(make_client: Any, redis_server: Any) -> None:
    c = make_client()
    job_id = c.post("/v1/generate", json={"seed": 4}).json()["job_id"]
    keys = Keys(c.app.state.settings.namespace)
    q = JobQueue(redis.Redis.from_url(redis_server.url), keys)  # play the worker's part by hand
    q.ensure_group()
    (d,) = q.read("w", 8, 100)
    q.start(d, "w", 3)
    q.finish(d, "w", [StoredShape({"glb": b"glTF-fake", "ply": b"ply-fake"}, b"npy", {"seed": 4})],
             timings={"sampling": 1.0}, batch_size=1, result_ttl=60, job_ttl=60)
    info = c.get(f"/v1/jobs/{job_id}").json()
    assert info["status"] == "succeeded" and info["results"][0]["latent_url"].endswith("/results/0/latent")
    glb = c.get(f"/v1/jobs/{job_id}/result")
    assert glb.content == b"glTF-fake" and glb.headers["content-type"] == "model/gltf-binary"
    assert c.get(f"/v1/jobs/{job_id}/results/0?format=ply").content == b"ply-fake"
    assert c.get(f"/v1/jobs/{job_id}/results/0/latent").content == b"npy"
    assert_error(c.get(f"/v1/jobs/{job_id}/results/0?format=obj"), 404, "result_not_found")
    assert_error(c.get(f"/v1/jobs/{job_id}/results/1"), 404, "result_not_found")
    q.redis.delete(keys.result(job_id, 0))  # what the result TTL does
    assert_error(c.get(f"/v1/jobs/{job_id}/result"), 410, "result_expired")
    assert_error(c.get(f"/v1/jobs/{job_id}/results/0/latent"), 410, "result_expired")


def test_a_seed_is_chosen_when_none_is_given(make_client: Any) -> None:
    c = make_client()
    job_id = c.post("/v1/generate").json()["job_id"]  # no body at all: every default
    assert isinstance(c.get(f"/v1/jobs/{job_id}").json()["params"]["seed"], int)


@pytest.mark.parametrize("body", [{"n": 0}, {"n": 17}, {"steps": 0}, {"sampler": "euler"}, {"seed": -1},
                                  {"format": "fbx"}, {"unknown": 1}, "not json"])
def test_validation_errors_are_422_with_error_type(make_client: Any, body: Any) -> None:
    c = make_client()
    kwargs = {"content": body, "headers": {"content-type": "application/json"}} if isinstance(body, str) \
        else {"json": body}
    assert_error(c.post("/v1/generate", **kwargs), 422, "validation_error")


def test_not_found_and_method_errors(make_client: Any) -> None:
    c = make_client()
    assert_error(c.get("/v1/jobs/AAAAAAAAAAAAAAAAAAAAAA"), 404, "job_not_found")
    assert_error(c.get("/v1/jobs/x"), 404, "job_not_found")
    assert_error(c.get("/v1/jobs/AAAAAAAAAAAAAAAAAAAAAA/events"), 404, "job_not_found")
    assert_error(c.get("/v2/nothing"), 404, "not_found")
    assert_error(c.put("/v1/generate"), 405, "method_not_allowed")
    assert_error(c.get("/v1/jobs/AAAAAAAAAAAAAAAAAAAAAA/result?format=fbx"), 422, "validation_error")


def test_invert_upload_checks(make_client: Any) -> None:
    c = make_client(max_upload_mb=0.01)  # 10 KiB
    ok = c.post("/v1/invert", files={"file": ("tet.bin", OBJ)}, data={"seed": "2", "steps": "3"})
    assert ok.status_code == 202, ok.text
    params = c.get(ok.json()["status_url"]).json()["params"]
    assert params["file_type"] == "obj" and params["seed"] == 2 and params["filename"] == "tet.bin"
    assert_error(c.post("/v1/invert", files={"file": ("x.obj", b"\x00\x01garbage" * 10)}), 415,
                 "unsupported_media_type")
    assert_error(c.post("/v1/invert", files={"file": ("x.obj", b"")}), 422, "validation_error")  # minLength 1
    assert_error(c.post("/v1/invert", data={"seed": "1"}), 422, "validation_error")
    assert_error(c.post("/v1/invert", files={"file": ("x.obj", OBJ)}, data={"seed": "-1"}), 422,
                 "validation_error")
    assert_error(c.post("/v1/invert", files={"file": ("x.obj", OBJ)}, data={"colour": "red"}), 422,
                 "validation_error")
    big = OBJ + b"# padding\n" * 2000  # ~20 KiB: over the file limit, under the multipart slack
    assert_error(c.post("/v1/invert", files={"file": ("big.obj", big)}), 413, "payload_too_large")
    huge = OBJ + b"# padding\n" * 20000  # ~200 KiB: refused from Content-Length alone
    assert_error(c.post("/v1/invert", files={"file": ("huge.obj", huge)}), 413, "payload_too_large")
    chunked = c.post("/v1/invert", content=iter([b"x" * 65536] * 4),
                     headers={"content-type": "multipart/form-data; boundary=zzz"})
    assert_error(chunked, 413, "payload_too_large")


def test_reconstruct_upload_checks(make_client: Any) -> None:
    import io

    import numpy as np
    from PIL import Image

    def npy(a: np.ndarray) -> bytes:
        buf = io.BytesIO()
        np.save(buf, a)
        return buf.getvalue()

    def png(w: int, h: int) -> bytes:
        buf = io.BytesIO()
        Image.new("RGB", (w, h), "white").save(buf, "PNG")
        return buf.getvalue()

    c = make_client(max_upload_mb=1)
    pts = np.random.default_rng(0).uniform(-1, 1, (400, 3))
    ok = c.post("/v1/reconstruct", files={"file": ("cloud.bin", npy(pts))}, data={"seed": "4", "steps": "3"})
    assert ok.status_code == 202, ok.text
    params = c.get(ok.json()["status_url"]).json()["params"]
    assert params["input_kind"] == "points" and params["file_type"] == "npy" and params["seed"] == 4
    image = c.post("/reconstruct", files={"file": ("view", png(96, 64))})  # the unversioned alias too
    assert image.status_code == 202 and c.get(image.json()["status_url"]).json()["params"]["file_type"] == "png"
    assert_error(c.post("/v1/reconstruct", files={"file": ("x.glb", b"PK\x03\x04" + bytes(200))}), 415,
                 "unsupported_media_type")
    for bad in (npy(pts[:10]), npy(np.where(pts > 0.99, np.nan, pts))):
        assert_error(c.post("/v1/reconstruct", files={"file": ("p", bad)}), 422, "invalid_input")
    mesh = assert_error(c.post("/v1/reconstruct", files={"file": ("p", OBJ)}), 415, "unsupported_media_type")
    assert "a mesh (OBJ): send meshes to /v1/invert" in mesh["error"]
    assert_error(c.post("/v1/reconstruct", files={"file": ("p", png(8, 8))}), 422, "invalid_input")
    lying = bytearray(png(64, 64))
    lying[16:24] = (50_000).to_bytes(4, "big") * 2
    assert_error(c.post("/v1/reconstruct", files={"file": ("p", bytes(lying))}), 422, "image_too_large")
    assert_error(c.post("/v1/reconstruct", files={"file": ("p", b"")}), 422, "validation_error")
    assert_error(c.post("/v1/reconstruct", files={"file": ("p", npy(pts))}, data={"sampler": "ddpm"}), 422,
                 "validation_error")  # noise='inverted' needs ddim
    assert_error(c.post("/v1/reconstruct", json={"seed": 1}), 422, "validation_error")  # no file field


def test_queue_full_is_429_with_retry_after(make_client: Any) -> None:
    c = make_client(max_queue=2, retry_after_s=7)
    for _ in range(2):
        assert c.post("/v1/generate", json={}).status_code == 202
    resp = c.post("/v1/generate", json={})
    assert_error(resp, 429, "queue_full")
    assert resp.headers["retry-after"] == "7"


def test_idempotency_key_returns_the_same_job(make_client: Any) -> None:
    c = make_client()
    first = c.post("/v1/generate", json={"n": 1}, headers={"Idempotency-Key": "abc"})
    again = c.post("/v1/generate", json={"n": 1}, headers={"Idempotency-Key": "abc"})
    assert first.status_code == again.status_code == 202
    assert first.json()["job_id"] == again.json()["job_id"] and again.headers["idempotent-replayed"] == "true"
    # the random seed was fixed once, so the replay is the very same job, not a new draw
    assert_error(c.post("/v1/generate", json={"n": 2}, headers={"Idempotency-Key": "abc"}), 409,
                 "idempotency_conflict")
    up = c.post("/v1/invert", files={"file": ("a.obj", OBJ)}, headers={"Idempotency-Key": "up"})
    assert c.post("/v1/invert", files={"file": ("a.obj", OBJ)},
                  headers={"Idempotency-Key": "up"}).json()["job_id"] == up.json()["job_id"]


def test_api_key(make_client: Any) -> None:
    c = make_client(api_key="s3cret")
    resp = c.post("/v1/generate", json={})
    assert_error(resp, 401, "unauthorized")
    assert resp.headers["www-authenticate"] == "Bearer"
    assert_error(c.get("/v1/models", headers={"Authorization": "Bearer wrong"}), 401, "unauthorized")
    assert c.post("/v1/generate", json={}, headers={"Authorization": "Bearer s3cret"}).status_code == 202
    assert c.get("/healthz").status_code == 200  # probes stay open


def test_not_ready_without_workers_but_alive(make_client: Any) -> None:
    c = make_client()
    assert c.get("/healthz").json() == {"status": "ok"}
    assert_error(c.get("/readyz"), 503, "not_ready")
    assert c.get("/v1/models").json() == {"models": [], "default": "chair"}  # the bundled default, until told
    metrics = c.get("/metrics")
    assert metrics.status_code == 200 and 'wavediff_queue_depth{model="chair"} 0.0' in metrics.text
    assert 'wavediff_workers{model="chair",state="ready"} 0.0' in metrics.text
    assert c.get("/docs").status_code == 200
    assert "/v1/invert" in c.get("/openapi.json").json()["paths"]


def test_submit_routes_have_unversioned_aliases(make_client: Any) -> None:
    c = make_client(max_upload_mb=0.01, api_key="k")
    auth = {"Authorization": "Bearer k"}
    paths = c.get("/openapi.json").json()["paths"]
    for job_type in JOB_TYPES:
        assert set(paths[f"/{job_type}"]) == set(paths[f"/v1/{job_type}"]) == {"post"}, job_type
    assert "/jobs/{job_id}" not in paths  # reading a job stays /v1
    assert_error(c.post("/generate", json={}), 401, "unauthorized")  # the aliases are guarded as /v1 is
    made = c.post("/generate", json={"seed": 5, "steps": 2}, headers=auth)
    assert made.status_code == 202 and made.json()["status_url"] == f"/v1/jobs/{made.json()['job_id']}"
    info = c.get(made.json()["status_url"], headers=auth).json()
    assert info["type"] == "generate" and info["params"]["seed"] == 5 and info["model"] == "chair"
    up = c.post("/invert", files={"file": ("t.obj", OBJ)}, data={"steps": "2"}, headers=auth)
    assert up.status_code == 202 and c.get(up.json()["status_url"], headers=auth).json()["type"] == "invert"
    huge = OBJ + b"# padding\n" * 20000  # the alias has the upload limit of /v1/invert
    assert_error(c.post("/invert", files={"file": ("huge.obj", huge)}, headers=auth), 413, "payload_too_large")
    assert_error(c.post("/generate", json={"n": 0}, headers=auth), 422, "validation_error")


def test_redis_down_is_503_not_500(make_client: Any) -> None:
    c = make_client(redis_url=f"redis://127.0.0.1:{free_port()}/0", redis_timeout_s=0.5)
    assert_error(c.post("/v1/generate", json={}), 503, "redis_unavailable")
    assert_error(c.get("/v1/jobs/AAAAAAAAAAAAAAAAAAAAAA"), 503, "redis_unavailable")
    assert_error(c.get("/readyz"), 503, "redis_unavailable")
    assert_error(c.get("/metrics"), 503, "redis_unavailable")
    assert c.get("/healthz").status_code == 200


def test_cors_closed_by_default_and_configurable(make_client: Any) -> None:
    closed = make_client().get("/healthz", headers={"Origin": "https://app.example"})
    assert "access-control-allow-origin" not in closed.headers
    opened = make_client(cors_origins=["https://app.example"]).get("/healthz",
                                                                   headers={"Origin": "https://app.example"})
    assert opened.headers["access-control-allow-origin"] == "https://app.example"


def test_server_never_imports_torch_or_models() -> None:
    code = ("import sys; from server.app import create_app; from server.cli import register; create_app(); "
            "bad = [m for m in ('torch', 'models', 'trimesh', 'numpy') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


def test_what_fuzzing_found_stays_fixed(make_client: Any) -> None:
    """Regressions from schemathesis --checks all (docs/reliability.md)."""
    c = make_client()
    for body in [{"steps": True}, {"n": "2"}, {"eta": False}, {"seed": "7"}]:  # JSON numbers only
        assert_error(c.post("/v1/generate", json=body), 422, "validation_error")
    for key in ["", "x" * 256, "tab\there"]:
        assert_error(c.post("/v1/generate", json={}, headers={"Idempotency-Key": key}), 422, "validation_error")
    resp = c.put("/v1/jobs/abcdefghijk")
    assert resp.status_code == 405 and resp.headers["allow"] == "DELETE, GET"  # both routes of the path
    # A form cannot send null: "null" and "" mean unset, and numbers in forms are strings.
    resp = c.post("/v1/invert", files={"file": ("a.obj", OBJ)}, data={"refine_steps": "null", "sampler": "",
                                                                     "steps": "3"})
    assert resp.status_code == 202, resp.text
    params = c.get(resp.headers["location"]).json()["params"]
    assert params["refine_steps"] is None and params["sampler"] is None and params["steps"] == 3
    schema = c.get("/openapi.json").json()
    cancel = schema["paths"]["/v1/jobs/{job_id}"]["delete"]["responses"]
    result = schema["paths"]["/v1/jobs/{job_id}/results/{k}"]["get"]["responses"]
    assert {"404", "409"} <= set(cancel) and {"404", "409", "410"} <= set(result)
    assert "upload" not in str(schema["components"]["schemas"].get("PartReplaceRequest", {}).get("properties", {}))
