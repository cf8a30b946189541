"""Access: the per-client rate limit (a token bucket in a real Redis), and that no route gives away another
job's data without its id."""

from __future__ import annotations

import re
import secrets
from typing import Any

from service_fixtures import wait_until

from wavediff.worker.protocol import Keys
from wavediff.worker.queue import JobQueue, StoredShape

pytest_plugins = ["service_fixtures"]


def test_rate_limit_is_off_by_default(make_client: Any) -> None:
    c = make_client(models=["chair"])
    assert all(c.get("/v1/models").status_code == 200 for _ in range(30))


# One token per 50 s: no bucket refills between two requests of a test, however slow the machine.
SLOW_RATE = 0.02


def test_rate_limit_per_client_with_retry_after(make_client: Any) -> None:
    c = make_client(models=["chair"], rate_limit_per_s=SLOW_RATE, rate_limit_burst=3)
    alice, bob = {"Authorization": "Bearer alice"}, {"Authorization": "Bearer bob"}
    assert [c.get("/v1/models", headers=alice).status_code for _ in range(3)] == [200] * 3
    over = c.get("/v1/models", headers=alice)
    assert over.status_code == 429 and over.json()["error_type"] == "rate_limited", over.text
    assert 1 <= int(over.headers["Retry-After"]) <= 1 / SLOW_RATE
    assert c.post("/v1/generate", json={"n": 1}, headers=alice).status_code == 429  # submissions count too
    assert c.get("/v1/models", headers=bob).status_code == 200  # another client has its own bucket
    assert c.get("/healthz", headers=alice).status_code == 200  # probes are not rate limited


def test_an_empty_bucket_refills_at_the_rate(make_client: Any) -> None:
    c = make_client(models=["chair"], rate_limit_per_s=2.0, rate_limit_burst=1)
    codes = [c.get("/v1/models").status_code for _ in range(50)]
    assert 429 in codes  # 50 requests in a row outrun 2/s
    wait_until(lambda: c.get("/v1/models").status_code == 200, 10, "a token to refill", interval=0.1)


def test_the_bucket_is_shared_by_every_api_process(make_client: Any, redis_server: Any) -> None:
    ns = f"t{secrets.token_hex(4)}"
    a = make_client(namespace=ns, models=["chair"], rate_limit_per_s=SLOW_RATE, rate_limit_burst=2)
    b = make_client(namespace=ns, models=["chair"], rate_limit_per_s=SLOW_RATE, rate_limit_burst=2)
    codes = [client.get("/v1/models").status_code for client in (a, b, a, b)]
    assert codes == [200, 200, 429, 429]


def test_no_route_leaks_another_jobs_data(make_client: Any, redis_server: Any) -> None:
    """A finished job with results, and another queued one: every GET route that takes no job id (and
    every error answer) mentions neither id, handle, file name nor parameters."""
    import redis

    c = make_client(models=["chair"])
    ns = c.app.state.settings.namespace  # type: ignore[attr-defined]
    secret_name = f"secret-{secrets.token_hex(4)}.obj"
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
    done = c.post("/v1/invert", files={"file": (secret_name, obj)}, data={"seed": "424242"}).json()["job_id"]
    queued = c.post("/v1/generate", json={"n": 1, "seed": 171717}).json()["job_id"]
    q = JobQueue(redis.Redis.from_url(redis_server.url), Keys(ns), "chair")
    q.ensure_group()
    d = next(x for x in q.read("w1", 2, 100) if x.job_id == done)
    assert isinstance(q.start(d, "w1", 3), int)
    q.finish(d, "w1", [StoredShape({"glb": b"glTF-bytes"}, latent=b"latent", meta={"seed": 424242})],
             timings={"total": 1.0}, batch_size=1, result_ttl=60, job_ttl=60)
    assert c.get(f"/v1/jobs/{done}").json()["status"] == "succeeded"
    secrets_ = [done, queued, secret_name, "424242", "171717", f"{done}:0"]
    paths = [p for p, ops in c.app.openapi()["paths"].items() if "get" in ops and "{" not in p]  # type: ignore[attr-defined]
    assert "/v1/models" in paths and "/metrics" in paths
    for path in paths + ["/v1/jobs", "/v1/jobs/", "/v1/results", "/v1/jobs/x" * 3]:
        body = c.get(path).text
        for s in secrets_:
            assert s not in body, (path, s)
    guesses = [done[:-1] + ("A" if done[-1] != "A" else "B"), done.upper(), done[:8], "0" * len(done)]
    for guess in guesses:
        resp = c.get(f"/v1/jobs/{guess}")
        assert resp.status_code == 404 and not any(s in resp.text for s in secrets_), resp.text
    assert re.fullmatch(r"[A-Za-z0-9_-]{22,}", done)  # ≥ 128 bits from secrets.token_urlsafe
