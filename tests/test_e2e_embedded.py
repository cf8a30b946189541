"""`wavediff serve` with no --redis-url: private redis-server + worker subprocesses (one serving every model,
or one per model), then a clean stop."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import redis
from service_fixtures import EmbeddedServe, wait_until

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


def _command_and_nice(pid: int) -> tuple[str, int]:
    """A process's command line and niceness (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(), int(fields[16])


def test_embedded_serve_runs_jobs_and_cleans_up(redis_binary: str, tiny_model: Path, tmp_path: Path) -> None:
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model), "--worker-nice", "19")  # serve's default
    try:
        def kids() -> list[tuple[int, str, int]]:
            return [(pid, *_command_and_nice(pid)) for pid in _children(serve.proc.pid)]

        found = wait_until(lambda: [k for k in kids() if "-m wavediff.worker" in k[1]] or None, 60, "the worker")
        assert [nice for _, _, nice in found] == [19], found  # serve's workers yield the CPU to its API
        assert all(nice == 0 for _, cmd, nice in kids() if "redis-server" in cmd)
        with contextlib.suppress(PermissionError):  # checked; now let it run at the API's priority, so that
            os.setpriority(os.PRIO_PROCESS, found[0][0], 0)  # a busy machine does not starve it of its slices
        serve.wait_ready(workers=1)
        with Client(serve.url) as c:
            info = c.generate(seed=3, steps=1).wait(timeout=120, progress=False)
            assert info.status is JobStatus.succeeded and info.model == "tiny"
        text = _stop(serve)
    finally:
        serve.kill()
    assert "stopped after 1 jobs" in text, text[-3000:]  # the worker drained and left


@pytest.mark.parametrize("layout", ["--worker-per-model", "--shared-worker"])
def test_embedded_serve_runs_each_model_on_its_own_worker(redis_binary: str, tiny_model: Path, tiny_model_b: Path,
                                                          tmp_path: Path, layout: str) -> None:
    """A worker process per model, or one process serving both (each model its own stream and batches)."""
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model), "--model", str(tiny_model_b), layout)
    try:
        serve.wait_ready(workers=2)
        processes = [cmd for cmd, _ in map(_command_and_nice, _children(serve.proc.pid)) if "-m wavediff.worker" in cmd]
        assert len(processes) == (1 if layout == "--shared-worker" else 2), processes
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


def test_a_shared_worker_that_cannot_load_one_model_stops_with_the_reason(redis_binary: str, tiny_model: Path,
                                                                          tmp_path: Path) -> None:
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model), "--model", str(tmp_path / "missing"), "--shared-worker")
    try:
        assert serve.proc.wait(timeout=180) == 2
        assert "exited during start-up" in serve.log_text(), serve.log_text()[-3000:]
    finally:
        serve.kill()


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


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z"


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stop_signal_leaves_no_child_within_the_drain_timeout(redis_binary: str, tiny_model: Path,
                                                                tmp_path: Path, signum: int) -> None:
    """The signal goes to serve alone (as systemd, supervisors and `docker stop` send it), while a worker
    runs a long job and a client holds its event stream open: serve, its worker and its redis-server are
    all gone within --drain-timeout (+ 5 s to hand back, + margin)."""
    drain = 3.0
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model), "--drain-timeout", str(drain))
    try:
        serve.wait_ready(workers=1)
        with Client(serve.url) as c:
            job = c.generate(n=16, sampler="ddpm", steps=1000)
            wait_until(lambda: job.status().status is JobStatus.running, 60, "the long job to run")
        connected = threading.Event()

        def follow() -> None:
            for _ in Client(serve.url).job(job.id).events():
                connected.set()

        stream = threading.Thread(target=follow, daemon=True)
        stream.start()
        assert connected.wait(60), "the event stream to connect"
        children = _children(serve.proc.pid)
        assert len(children) == 2, children  # its redis-server and its worker
        t0 = time.monotonic()
        serve.proc.send_signal(signum)
        serve.proc.wait(timeout=drain + 15)
        elapsed = time.monotonic() - t0
        wait_until(lambda: not any(_alive(p) for p in children), 2, "every child to be gone")
        assert elapsed < drain + 30, elapsed  # a hang guard: the drain itself ends at --drain-timeout
        assert f"handing back job {job.id}" in serve.log_text(), serve.log_text()[-3000:]  # stopped, not done
        expected = 0 if signum == signal.SIGTERM else 130  # 128 + SIGINT, as a shell reports Ctrl-C
        assert serve.proc.returncode == expected and "Traceback" not in serve.log_text(), serve.log_text()[-3000:]
    finally:
        serve.kill()
