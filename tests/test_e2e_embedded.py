"""`wavediff serve` with no --redis-url: private redis-server + worker subprocess, then a clean stop."""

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


def test_embedded_serve_runs_jobs_and_cleans_up(redis_binary: str, tiny_model: Path, tmp_path: Path) -> None:
    port, log = free_port(), tmp_path / "serve.log"
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAVEDIFF_")}
    env.update(PYTHONUNBUFFERED="1", WAVEDIFF_THREADS="1")
    with log.open("wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "wavediff.server", "--port", str(port),
                                 "--model", str(tiny_model)],
                                cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        with Client(f"http://127.0.0.1:{port}") as c:
            deadline = time.monotonic() + 120
            while True:  # serve answers only once its worker has loaded the model
                try:
                    if c.ready()["workers"] == 1:
                        break
                except Exception:
                    assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
                    time.sleep(0.3)
            info = c.generate(seed=3, steps=1).wait(timeout=120, progress=False)
            assert info.status is JobStatus.succeeded
        redis_port = int(re.search(r"redis://127\.0\.0\.1:(\d+)/0", log.read_text()).group(1))  # type: ignore[union-attr]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    text = log.read_text()
    assert "stopped after 1 jobs" in text, text[-3000:]  # the worker drained and left
    with pytest.raises(redis.ConnectionError):
        redis.Redis(port=redis_port, socket_connect_timeout=1).ping()  # and its redis-server is gone
