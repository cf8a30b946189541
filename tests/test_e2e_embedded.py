"""`wavediff serve` with no --redis-url: private redis-server + a worker subprocess per model, then a clean
stop."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import redis

from wavediff.client import Client, JobStatus
from wavediff.server.embedded import free_port

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow


def _serve(tmp_path: Path, *args: str) -> tuple[subprocess.Popen[bytes], int, Path]:
    port, log = free_port(), tmp_path / "serve.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEDIFF_")}
    env.update(PYTHONUNBUFFERED="1", WAVEDIFF_THREADS="1")
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "wavediff.server", "--port", str(port), *args],
                                cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT)
    return proc, port, log


def _wait_ready(c: Client, proc: subprocess.Popen[bytes], log: Path, workers: int) -> None:
    deadline = time.monotonic() + 120
    while True:  # serve answers only once its workers have loaded their models
        try:
            if c.ready()["workers"] == workers:
                return
        except Exception:
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.3)


def _stop(proc: subprocess.Popen[bytes], log: Path) -> str:
    """SIGTERM serve; its log, once its redis-server is shown gone."""
    found = re.search(r"redis://127\.0\.0\.1:(\d+)/0", log.read_text())
    assert found, log.read_text()[-3000:]
    redis_port = int(found.group(1))
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    with pytest.raises(redis.ConnectionError):
        redis.Redis(port=redis_port, socket_connect_timeout=1).ping()  # its redis-server is gone
    return log.read_text()


def test_embedded_serve_runs_jobs_and_cleans_up(redis_binary: str, tiny_model: Path, tmp_path: Path) -> None:
    proc, port, log = _serve(tmp_path, "--model", str(tiny_model))
    try:
        with Client(f"http://127.0.0.1:{port}") as c:
            _wait_ready(c, proc, log, workers=1)
            info = c.generate(seed=3, steps=1).wait(timeout=120, progress=False)
            assert info.status is JobStatus.succeeded and info.model == "tiny"
        text = _stop(proc, log)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "stopped after 1 jobs" in text, text[-3000:]  # the worker drained and left


def test_embedded_serve_starts_a_worker_per_model(redis_binary: str, tiny_model: Path, tiny_model_b: Path,
                                                  tmp_path: Path) -> None:
    proc, port, log = _serve(tmp_path, "--model", str(tiny_model), "--model", str(tiny_model_b))
    try:
        with Client(f"http://127.0.0.1:{port}") as c:
            _wait_ready(c, proc, log, workers=2)
            assert c.ready()["models"] == {"tiny": {"ready": True, "workers": 1},
                                           "tiny-b": {"ready": True, "workers": 1}}
            listing = {m.name: m.default for m in c.models()}
            assert listing == {"tiny": True, "tiny-b": False}  # the first --model is the default
            first = c.generate(seed=3, steps=1).wait(timeout=120, progress=False)
            second = c.generate(seed=3, steps=1, model="tiny-b").wait(timeout=120, progress=False)
            assert (first.model, second.model) == ("tiny", "tiny-b") and first.worker != second.worker
        text = _stop(proc, log)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert text.count("stopped after 1 jobs") == 2, text[-3000:]  # each model's worker ran its job


def test_embedded_serve_with_no_model_serves_every_bundled_model(redis_binary: str, tmp_path: Path) -> None:
    """The README's serve command: the bundled chair and table, side by side, each job on its own model."""
    from wavediff.server.embedded import bundled_models

    bundled = bundled_models()
    if len(bundled) < 2:
        pytest.skip("this checkout bundles one model")
    proc, port, log = _serve(tmp_path)
    try:
        with Client(f"http://127.0.0.1:{port}") as c:
            _wait_ready(c, proc, log, workers=len(bundled))
            cards = {m.name: m for m in c.models()}
            assert sorted(cards) == sorted(bundled) and cards[bundled[0]].default
            assert all(card.version and card.category == card.name for card in cards.values())
            jobs = {name: c.generate(seed=1, model=name) for name in bundled}  # each model's default sampler
            done = {name: job.wait(timeout=180, progress=False) for name, job in jobs.items()}
            assert all(info.status is JobStatus.succeeded and info.model == name for name, info in done.items())
            assert len({info.worker for info in done.values()}) == len(bundled)
        _stop(proc, log)
    finally:
        if proc.poll() is None:
            proc.kill()
