"""`wavediff serve` with no --redis-url: private redis-server + a worker subprocess per model, then a clean
stop."""

from __future__ import annotations

from pathlib import Path

import pytest
import redis
from service_fixtures import EmbeddedServe

from wavediff.client import Client, JobStatus

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow


def _stop(serve: EmbeddedServe) -> str:
    """SIGTERM serve; its log, once its redis-server is shown gone."""
    redis_port = serve.redis_port()
    assert serve.stop() == 0
    with pytest.raises(redis.ConnectionError):
        redis.Redis(port=redis_port, socket_connect_timeout=1).ping()  # its redis-server is gone
    return serve.log_text()


def test_embedded_serve_runs_jobs_and_cleans_up(redis_binary: str, tiny_model: Path, tmp_path: Path) -> None:
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model))
    try:
        serve.wait_ready(workers=1)
        with Client(serve.url) as c:
            info = c.generate(seed=3, steps=1).wait(timeout=120, progress=False)
            assert info.status is JobStatus.succeeded and info.model == "tiny"
        text = _stop(serve)
    finally:
        serve.kill()
    assert "stopped after 1 jobs" in text, text[-3000:]  # the worker drained and left


def test_embedded_serve_starts_a_worker_per_model(redis_binary: str, tiny_model: Path, tiny_model_b: Path,
                                                  tmp_path: Path) -> None:
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model), "--model", str(tiny_model_b))
    try:
        serve.wait_ready(workers=2)
        with Client(serve.url) as c:
            assert c.ready()["models"] == {"tiny": {"ready": True, "workers": 1},
                                           "tiny-b": {"ready": True, "workers": 1}}
            listing = {m.name: m.default for m in c.models()}
            assert listing == {"tiny": True, "tiny-b": False}  # the first --model is the default
            first = c.generate(seed=3, steps=1).wait(timeout=120, progress=False)
            second = c.generate(seed=3, steps=1, model="tiny-b").wait(timeout=120, progress=False)
            assert (first.model, second.model) == ("tiny", "tiny-b") and first.worker != second.worker
        text = _stop(serve)
    finally:
        serve.kill()
    assert text.count("stopped after 1 jobs") == 2, text[-3000:]  # each model's worker ran its job


def test_embedded_serve_with_no_model_serves_every_bundled_model(redis_binary: str, tmp_path: Path) -> None:
    """The README's serve command: the bundled chair and table, side by side, each job on its own model."""
    from wavediff.server.embedded import bundled_models

    bundled = bundled_models()
    if len(bundled) < 2:
        pytest.skip("this checkout bundles one model")
    serve = EmbeddedServe(tmp_path)
    try:
        serve.wait_ready(workers=len(bundled), timeout=180)
        with Client(serve.url) as c:
            cards = {m.name: m for m in c.models()}
            assert sorted(cards) == sorted(bundled) and cards[bundled[0]].default
            assert all(card.version and card.category == card.name for card in cards.values())
            jobs = {name: c.generate(seed=1, model=name) for name in bundled}  # each model's default sampler
            done = {name: job.wait(timeout=180, progress=False) for name, job in jobs.items()}
            assert all(info.status is JobStatus.succeeded and info.model == name for name, info in done.items())
            assert len({info.worker for info in done.values()}) == len(bundled)
        _stop(serve)
    finally:
        serve.kill()
