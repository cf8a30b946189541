"""Hostile inputs against a real stack (private redis-server, the API under uvicorn, one worker process
with short budgets): every file of ``tests/hostile_files.py`` and every hostile request ends in a clean
4xx or a failed job with a reason for users; the worker stays alive with bounded memory; other jobs run."""

from __future__ import annotations

import re
import socket
import time
from collections.abc import Iterator
from http.client import HTTPConnection
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import httpx
import pytest
from hostile_files import HOSTILE, JOB_ERRORS, RAW, obj_triangle_soup

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow

HEAD_TIMEOUT_S = 2.0
BUDGETS = ["--mesh-timeout", "3", "--mesh-memory-mb", "2048", "--job-timeout", "8"]


@pytest.fixture(scope="module")
def stack(make_stack: Any) -> Any:
    s = make_stack(api_env={"WAVEDIFF_HEAD_TIMEOUT_S": str(HEAD_TIMEOUT_S), "WAVEDIFF_BODY_IDLE_TIMEOUT_S": "2"})
    s.add_worker(args=[*s.fast_worker_args, *BUDGETS, "--formats", "glb"])
    return s


@pytest.fixture
def http(stack: Any) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=stack.url, timeout=60) as c:
        yield c


def _rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+)", status).group(1)) / 1024  # type: ignore[union-attr]


def _wait(http: httpx.Client, job_id: str, timeout: float = 120) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        info = http.get(f"/v1/jobs/{job_id}").json()
        if info["status"] in ("succeeded", "failed", "canceled"):
            return info
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} stuck: {info}")


def _assert_error(resp: httpx.Response, status: int, error_type: str | None = None) -> dict[str, Any]:
    assert resp.status_code == status, (resp.status_code, resp.text[:500])
    body = resp.json()
    assert set(body) == {"error", "error_type"}, body
    assert error_type is None or body["error_type"] == error_type, body
    assert not RAW.search(body["error"]), body
    return body


def test_every_hostile_file(stack: Any, http: httpx.Client) -> None:
    worker = stack.workers[0]
    rss_before = _rss_mb(worker.pid)
    accepted: dict[str, str] = {}
    for h in HOSTILE:
        resp = http.post("/v1/invert", files={"file": (h.name, h.make())},
                         data={"steps": "2", "refine_steps": "0", "noise": "seed"})
        if h.status is None:
            assert resp.status_code == 202, (h.name, resp.text)
            accepted[h.name] = resp.json()["job_id"]
        else:
            _assert_error(resp, h.status, h.error_type)
    outcomes = {name: _wait(http, job_id) for name, job_id in accepted.items()}
    for name, info in outcomes.items():
        if info["status"] == "failed":
            assert info["error"]["error_type"] in JOB_ERRORS, (name, info["error"])
            assert not RAW.search(info["error"]["error"]), (name, info["error"])
        else:
            assert info["status"] == "succeeded", (name, info)
    for h in HOSTILE:
        if h.job_error is not None:  # the degenerate ones fail with their own sentence
            error = outcomes[h.name]["error"]
            assert error["error_type"] == h.job_error[0] and h.job_error[1] in error["error"], (h.name, error)
    soup = outcomes["triangle_soup.obj"]
    assert soup["status"] == "failed" and soup["error"]["error_type"] == "mesh_too_complex", soup
    assert outcomes["external_refs.obj"]["status"] == "succeeded"  # its geometry is fine; its references ignored
    assert outcomes["latin1.obj"]["status"] == "succeeded"
    assert worker.alive() and stack.workers == [worker]
    assert _rss_mb(worker.pid) < rss_before + 300, (rss_before, _rss_mb(worker.pid))
    job = http.post("/v1/generate", json={"n": 1, "steps": 2}).json()["job_id"]  # and it still works
    assert _wait(http, job)["status"] == "succeeded"


def test_a_job_over_its_wall_clock_limit_fails_with_a_reason(http: httpx.Client, stack: Any) -> None:
    """--job-timeout 8: 16 shapes × 1000 DDPM steps on the tiny model run longer, and stop at a step."""
    t0 = time.monotonic()
    job = http.post("/v1/generate", json={"n": 16, "steps": 1000, "sampler": "ddpm"}).json()["job_id"]
    # its event stream stays open past the body idle timeout (2 s): that timeout is for bodies only
    with http.stream("GET", f"/v1/jobs/{job}/events") as events:
        lines = [line for line in events.iter_lines()]
    assert "event: done" in lines and time.monotonic() - t0 > 4, lines[-5:]
    info = _wait(http, job, timeout=60)
    assert info["status"] == "failed" and info["error"]["error_type"] == "job_timeout", info
    assert "limit of 8 s per job" in info["error"]["error"]
    assert time.monotonic() - t0 < 120  # a hang guard; 16 × 1000 steps take minutes on any CPU here
    after = http.post("/v1/generate", json={"n": 1, "steps": 2}).json()["job_id"]
    assert _wait(http, after)["status"] == "succeeded"


def test_the_same_soup_inline_in_a_manipulation_job(http: httpx.Client) -> None:
    import base64

    body = {"a": {"mesh": base64.b64encode(obj_triangle_soup()).decode()}, "b": {"seed": 1}, "alphas": [0.5],
            "steps": 2}
    resp = http.post("/v1/interpolate", json=body)
    assert resp.status_code == 202, resp.text
    info = _wait(http, resp.json()["job_id"])
    assert info["status"] == "failed" and info["error"]["error_type"] == "mesh_too_complex", info


# --- hostile requests -----------------------------------------------------------------------------------


def test_a_100_mb_json_body_is_refused_before_it_is_read(http: httpx.Client) -> None:
    big = b'{"n": 1, "pad": "' + b"x" * (100 * 2**20) + b'"}'
    t0 = time.monotonic()
    _assert_error(http.post("/v1/interpolate", content=big, headers={"content-type": "application/json"}), 413,
                  "payload_too_large")
    assert time.monotonic() - t0 < 120  # a hang guard: refused from Content-Length, never read


def test_a_generate_body_is_small(http: httpx.Client) -> None:
    _assert_error(http.post("/v1/generate", content=b'{"n": 1, "x": "' + b"y" * 2**21 + b'"}',
                            headers={"content-type": "application/json"}), 413, "payload_too_large")


def test_a_body_that_stops_arriving_gets_a_408(stack: Any) -> None:
    url = urlparse(stack.url)
    with socket.create_connection((url.hostname, url.port), timeout=10) as s:
        s.sendall(b"POST /v1/generate HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                  b"Content-Length: 100\r\n\r\n{\"n\": 1")
        t0 = time.monotonic()
        s.settimeout(60)
        reply = s.recv(4096)
        seconds = time.monotonic() - t0
        while b"request_timeout" not in reply and len(reply) < 8192:
            reply += s.recv(4096)
        assert reply.startswith(b"HTTP/1.1 408") and seconds >= 1.5, (reply, seconds)  # not before the 2 s


def test_deeply_nested_json(http: httpx.Client) -> None:
    deep = b'{"a": ' + b"[" * 200_000 + b"]" * 200_000 + b', "b": {"seed": 1}}'
    _assert_error(http.post("/v1/interpolate", content=deep, headers={"content-type": "application/json"}), 400)
    _assert_error(http.post("/v1/generate", content=b"[" * 50_000, headers={"content-type": "application/json"}),
                  400)


def test_malformed_multipart(http: httpx.Client) -> None:
    headers = {"content-type": "multipart/form-data; boundary=XYZ"}
    cut = http.post("/v1/invert", content=b"--XYZ\r\nContent-Disposition: form-data; name=\"file\"\r\n"
                    b"\r\nunterminated", headers=headers)  # the parser drops the unterminated part
    _assert_error(cut, 422, "validation_error")
    _assert_error(http.post("/v1/invert", content=b"no boundary at all",
                            headers={"content-type": "multipart/form-data"}), 400)


def test_non_utf8_form_fields(http: httpx.Client) -> None:
    boundary = "b0und"
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"steps\"\r\n\r\n".encode() + b"\xff\xfe2\r\n"
            + f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"t.obj\"\r\n\r\n".encode()
            + b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n\r\n" + f"--{boundary}--\r\n".encode())
    resp = http.post("/v1/invert", content=body, headers={"content-type": f"multipart/form-data; boundary={boundary}"})
    assert resp.status_code in (400, 422), resp.text
    _assert_error(resp, resp.status_code)


def test_slow_clients_do_not_starve_others(stack: Any, http: httpx.Client) -> None:
    """50 connections that send part of a request head and then nothing (slowloris), and 50 that send
    nothing: others are still served at once, and every one of them is closed after the head timeout."""
    url = urlparse(stack.url)
    slow = []
    for _ in range(50):
        s = socket.create_connection((url.hostname, url.port), timeout=5)
        s.sendall(b"POST /v1/generate HTTP/1.1\r\nHost: x\r\nContent-Length: 100\r\n")
        slow.append(s)
    slow += [socket.create_connection((url.hostname, url.port), timeout=5) for _ in range(50)]
    try:
        assert http.get("/healthz").status_code == 200
        # served while the slow connections were still held open (before their head timer closed them)
        slow[0].setblocking(False)
        with pytest.raises(BlockingIOError):
            slow[0].recv(1)
        slow[0].setblocking(True)
        closed = 0
        for s in slow:
            s.settimeout(60)  # a wait for the close, however late the server's timer runs
            try:
                closed += s.recv(1) == b""
            except ConnectionError:
                closed += 1
            except TimeoutError:
                pass
        assert closed == len(slow), f"{closed} of {len(slow)} slow connections closed"
        # an idle keep-alive connection between requests is uvicorn's to time out (30 s), not the head timer's
        kept = HTTPConnection(url.hostname, url.port, timeout=5)
        kept.request("GET", "/healthz")
        assert kept.getresponse().read() and kept.sock is not None
        sock = kept.sock
        time.sleep(HEAD_TIMEOUT_S + 0.5)  # idle at least past the head timeout (a duration, not a wait)
        kept.request("GET", "/healthz")  # raises (RemoteDisconnected) if the server had closed it
        assert kept.getresponse().status == 200 and kept.sock is sock
        kept.close()
    finally:
        for s in slow:
            s.close()
