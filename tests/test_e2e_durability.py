"""Accepted work survives: a redis-server killed with SIGKILL mid-run (restarted on its append-only file),
and an API process killed and restarted. Every accepted job must reach a final state with its result."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis
from service_fixtures import ApiProcess, EmbeddedServe, Stack, wait_until

from wavediff.server.embedded import RedisServer

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow

JOBS = 50


def _submit(url: str, n: int) -> list[str]:
    with httpx.Client(base_url=url, timeout=10) as http:
        return [http.post("/v1/generate", json={"seed": i, "steps": 2}).json()["job_id"] for i in range(n)]


def _final_states(url: str, ids: list[str], timeout: float) -> dict[str, Any]:
    """Each job's final info; a 503 (Redis restarting) or a refused connection (API restarting) is retried."""
    done: dict[str, Any] = {}

    def all_final() -> bool:
        with httpx.Client(base_url=url, timeout=5) as http:
            for job_id in ids:
                if job_id in done:
                    continue
                try:
                    resp = http.get(f"/v1/jobs/{job_id}")
                except httpx.TransportError:
                    return False
                if resp.status_code == 503:
                    return False
                assert resp.status_code == 200, f"job {job_id} lost: {resp.status_code} {resp.text}"
                if resp.json()["status"] in ("succeeded", "failed", "canceled"):
                    done[job_id] = resp.json()
        return len(done) == len(ids)

    wait_until(all_final, timeout, f"{len(ids)} jobs to finish", interval=0.5)
    return done


def _status(url: str, job_id: str) -> str:
    with httpx.Client(base_url=url, timeout=10) as http:
        return str(http.get(f"/v1/jobs/{job_id}").json()["status"])


def _assert_all_succeeded(url: str, done: dict[str, Any]) -> None:
    failed = {k: v["error"] for k, v in done.items() if v["status"] != "succeeded"}
    assert not failed, failed
    with httpx.Client(base_url=url, timeout=10) as http:
        for job_id in done:
            assert http.get(f"/v1/jobs/{job_id}/result").content[:4] == b"glTF"


def _redis_pid(serve: EmbeddedServe) -> int | None:
    """The pid of serve's redis-server child; None while there is none."""
    out = subprocess.run(["pgrep", "-P", str(serve.proc.pid), "-f", "redis-server"], capture_output=True, text=True)
    return int(out.stdout.split()[0]) if out.stdout.split() else None


def test_embedded_redis_killed_mid_run_is_restarted_and_loses_no_job(redis_binary: str, tiny_model: Path,
                                                                      tmp_path: Path) -> None:
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model))
    try:
        serve.wait_ready(workers=1)
        ids = _submit(serve.url, JOBS)
        old = _redis_pid(serve)
        assert old is not None
        title = Path(f"/proc/{old}/cmdline").read_text()  # redis-server retitles itself "redis-server HOST:PORT"
        embedded = redis.Redis(port=int(title.split(":")[-1].split()[0].strip("\0")))
        assert embedded.config_get("appendfsync") == {"appendfsync": "always"}  # on disk before the 202
        embedded.close()
        subprocess.run(["kill", "-9", str(old)], check=True)
        wait_until(lambda: _redis_pid(serve) not in (None, old), 20, "serve to restart its redis-server")
        done = _final_states(serve.url, ids, timeout=240)
        _assert_all_succeeded(serve.url, done)
        assert "restarting it on its data" in serve.log_text()
    finally:
        serve.stop()
        serve.kill()


def test_a_deployment_s_redis_killed_and_restarted_on_its_append_only_file(tiny_model: Path, log_dir: Path,
                                                                             redis_binary: str, tmp_path: Path) -> None:
    """``--redis-url`` deployments (compose runs Redis with an append-only file): the same, with the API and
    worker apart."""
    redis = RedisServer(workdir=tmp_path / "redis", appendonly=True)
    redis.start()
    stack = Stack(redis, tiny_model, log_dir)
    try:
        stack.add_worker(["--threads", "1", "--max-wait-ms", "50"])
        ids = _submit(stack.url, JOBS)
        wait_until(lambda: _status(stack.url, ids[0]) != "queued", 60, "the first job to start")  # mid-run
        assert redis.proc is not None
        redis.proc.kill()
        redis.proc.wait()
        redis.restart()
        done = _final_states(stack.url, ids, timeout=240)
        _assert_all_succeeded(stack.url, done)
    finally:
        stack.stop()
        redis.stop()


def test_jobs_accepted_the_moment_before_redis_server_is_killed_are_kept(tiny_model: Path, log_dir: Path,
                                                                         redis_binary: str, tmp_path: Path) -> None:
    """With ``appendfsync always`` a 202 means the job is on disk: kill -9 right after the last one, three
    times, and every accepted id is still known (no worker runs, so they stay queued)."""
    redis = RedisServer(workdir=tmp_path / "redis", appendonly=True)
    redis.start()
    stack = Stack(redis, tiny_model, log_dir)
    accepted: list[str] = []
    try:
        with httpx.Client(base_url=stack.url, timeout=10) as http:
            for _ in range(3):
                for seed in range(20):
                    def post(seed: int = seed) -> bool:  # 503 while the API reconnects to the new server
                        resp = http.post("/v1/generate", json={"seed": seed, "steps": 2})
                        if resp.status_code == 202:
                            accepted.append(resp.json()["job_id"])
                        return resp.status_code == 202
                    wait_until(post, 20, "a job to be accepted", interval=0.2)
                assert redis.proc is not None
                redis.proc.kill()
                redis.proc.wait()
                redis.restart()
            wait_until(lambda: http.get(f"/v1/jobs/{accepted[0]}").status_code != 503, 20, "the API to reconnect")
            statuses = {job_id: http.get(f"/v1/jobs/{job_id}").status_code for job_id in accepted}
        assert len(accepted) == 60
        assert statuses == dict.fromkeys(accepted, 200)
    finally:
        stack.stop()
        redis.stop()


def test_the_api_killed_and_restarted_loses_no_job(tiny_model: Path, log_dir: Path, redis_server: Any) -> None:
    stack = Stack(redis_server, tiny_model, log_dir)
    try:
        stack.add_worker(["--threads", "1", "--max-wait-ms", "50"])
        ids = _submit(stack.url, JOBS)
        stack.api.kill9()
        stack.api = ApiProcess(redis_server.url, log_dir, port=stack.api.port)
        done = _final_states(stack.url, ids, timeout=240)
        _assert_all_succeeded(stack.url, done)
    finally:
        stack.stop()
