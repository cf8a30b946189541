"""Real-process fixtures for the service tests: a throwaway ``redis-server`` on a free port (never the
machine's shared Redis), the API under uvicorn in a subprocess, and worker subprocesses running the
tiny random model saved to a temp folder (``tiny``; ``tiny-b``, other weights, for a second model). Use
with ``pytest_plugins = ["tests.service_fixtures"]``.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest

from wavediff.server.embedded import RedisServer, free_port, ready_workers, worker_command

T = TypeVar("T")

REPO = Path(__file__).resolve().parents[1]
# Short timings so reclaim/heartbeat tests take seconds, and one torch thread per worker on 2 cores.
FAST_WORKER_ARGS = ["--threads", "1", "--heartbeat-ms", "200", "--reclaim-idle-ms", "1500",
                    "--max-wait-ms", "150", "--log-level", "info"]


def wait_until(predicate: Callable[[], T], timeout: float, what: str, interval: float = 0.05) -> T:
    """``predicate()``'s first truthy value, polled every ``interval`` s; fails after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


def setup_missing(reason: str, flag: str = "WAVEDIFF_REQUIRE_BROWSER") -> None:
    """Skip a test whose optional set-up is missing (Chromium and the UI bundle; the LFD tool); fail instead
    where ``flag`` is 1, as ``make test`` sets it, since it installs them."""
    if os.environ.get(flag) == "1":
        pytest.fail(f"{reason} ({flag}=1)")
    pytest.skip(reason)


def terminate(proc: subprocess.Popen[bytes], timeout: float) -> int:
    """SIGTERM ``proc``, SIGKILL it after ``timeout`` s; its exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.update(extra or {})
    return env


class ApiProcess:
    """``python -m wavediff.server --redis-url URL`` (the `wavediff serve --redis-url` code path)."""

    def __init__(self, redis_url: str, log_dir: Path, env: dict[str, str] | None = None, port: int = 0) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log_dir / f"api-{self.port}.log"
        cmd = [sys.executable, "-m", "wavediff.server", "--redis-url", redis_url, "--host", "127.0.0.1",
               "--port", str(self.port), "--log-level", "warning"]
        with self.log.open("ab") as out:
            self.proc = subprocess.Popen(cmd, cwd=tempfile.gettempdir(), env=_env(env), stdout=out,
                                         stderr=subprocess.STDOUT)
        wait_until(self._healthy, 30, "the API to answer /healthz")

    def kill9(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)

    def _healthy(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"API exited: {self.log.read_text()[-2000:]}")
        try:
            return httpx.get(f"{self.url}/healthz", timeout=1).status_code == 200
        except httpx.TransportError:
            return False

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()


class WorkerProcess:
    """``python -m wavediff.worker`` on the tiny model; ``log_text()`` for assertions and failure messages."""

    def __init__(self, redis_url: str, model: Path, log_dir: Path, args: list[str] | None = None) -> None:
        self.log = log_dir / f"worker-{time.monotonic_ns()}.log"
        cmd = worker_command(redis_url, str(model), extra=args if args is not None else FAST_WORKER_ARGS)
        with self.log.open("wb") as out:
            self.proc = subprocess.Popen(cmd, cwd=tempfile.gettempdir(), env=_env(), stdout=out,
                                         stderr=subprocess.STDOUT)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")

    def kill9(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self, timeout: float = 30) -> int:
        return terminate(self.proc, timeout)


class Stack:
    """Redis + API + workers, torn down in reverse order."""

    def __init__(self, redis: RedisServer, model: Path, log_dir: Path,
                 api_env: dict[str, str] | None = None) -> None:
        self.redis, self.model, self.log_dir = redis, model, log_dir
        self.api = ApiProcess(redis.url, log_dir, api_env)
        self.workers: list[WorkerProcess] = []

    @property
    def url(self) -> str:
        return self.api.url

    def add_worker(self, args: list[str] | None = None, wait: bool = True, model: Path | None = None
                   ) -> WorkerProcess:
        """A worker of ``model`` (default: the stack's)."""
        w = WorkerProcess(self.redis.url, model or self.model, self.log_dir, args)
        self.workers.append(w)
        if wait:
            self.wait_ready(sum(x.alive() for x in self.workers))
        return w

    def wait_ready(self, n: int, timeout: float = 90, model: str | None = None) -> None:
        """Until ``n`` workers (of ``model``, if given) are ready."""
        def ready() -> bool:
            for w in self.workers:
                if not w.alive() and w.proc.returncode not in (0, -9):
                    raise AssertionError(f"worker exited {w.proc.returncode}: {w.log_text()[-2000:]}")
            return ready_workers(self.redis.url, model=model) >= n

        wait_until(ready, timeout, f"{n} ready worker(s){f' of {model}' if model else ''}", interval=0.2)

    wait_until = staticmethod(wait_until)
    fast_worker_args = FAST_WORKER_ARGS

    def worker_by_id(self, worker_id: str) -> WorkerProcess:
        pid = int(worker_id.rsplit("-", 2)[1])
        return next(w for w in self.workers if w.pid == pid)

    def stop(self) -> None:
        for w in self.workers:
            w.stop()
        self.api.stop()


def _default_stop_signals() -> None:
    """In serve's child process before exec: SIGINT and SIGTERM at their defaults, as a terminal or a
    supervisor starts serve. A suite launched in the background by a non-interactive shell (``make test &``)
    inherits SIGINT ignored, and a process that starts with SIGINT ignored keeps ignoring it once uvicorn
    re-raises it at the end of its shutdown, so it would exit 0 instead of 130."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class EmbeddedServe:
    """``wavediff serve`` with no --redis-url (``python -m wavediff.server``): its own redis-server and its
    workers, as the README's serve command runs them. ``env`` is added to a copy of the environment without
    any ``WAVEDIFF_*`` of the caller's.

    Its workers run at nice 0 unless ``args`` set ``--worker-nice``: serve's default, 19, lets any other
    process on the machine go first, so beside a CPU hog a worker would wait minutes for its first slice and
    every wait on it would measure the other load (the default itself is checked by one test)."""

    def __init__(self, cwd: Path, *args: str, env: dict[str, str] | None = None) -> None:
        if "--worker-nice" not in args:
            args = (*args, "--worker-nice", "0")
        self.port, self.log = free_port(), cwd / "serve.log"
        self.url = f"http://127.0.0.1:{self.port}"
        clean = {k: v for k, v in os.environ.items() if not k.startswith("WAVEDIFF_")}
        clean.update(PYTHONUNBUFFERED="1", WAVEDIFF_THREADS="1", **(env or {}))
        with self.log.open("wb") as out:
            self.proc = subprocess.Popen([sys.executable, "-m", "wavediff.server", "--port", str(self.port), *args],
                                         cwd=cwd, env=clean, stdout=out, stderr=subprocess.STDOUT,
                                         preexec_fn=_default_stop_signals)

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_ready(self, workers: int, headers: dict[str, str] | None = None, timeout: float = 120) -> None:
        """Until /readyz counts ``workers`` (serve answers only once its workers have loaded their models)."""
        def ready() -> bool:
            assert self.proc.poll() is None, self.log_text()[-3000:]
            try:
                return httpx.get(f"{self.url}/readyz", headers=headers, timeout=5).json().get("workers") == workers
            except (httpx.HTTPError, ValueError):
                return False

        wait_until(ready, timeout, f"serve with {workers} ready worker(s)", interval=0.3)

    def redis_port(self) -> int:
        found = re.search(r"redis://127\.0\.0\.1:(\d+)/0", self.log_text())
        assert found, self.log_text()[-3000:]
        return int(found.group(1))

    def stop(self, timeout: float = 60) -> int:
        """SIGTERM, as supervisors send it; the exit code."""
        return terminate(self.proc, timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture(scope="session")
def redis_binary() -> str:
    binary = shutil.which("redis-server")
    if binary is None:
        pytest.skip("redis-server is not installed (apt-get install redis-server)")
    return binary


@pytest.fixture(scope="module")
def redis_server(redis_binary: str) -> Iterator[RedisServer]:
    """A private redis-server (free port, temp dir, --save '' --appendonly no) for one test module."""
    server = RedisServer().start()
    yield server
    server.stop()


def _random_model(factory: pytest.TempPathFactory, name: str, seed: int) -> Path:
    pipeline = pytest.importorskip("wavediff.models.inference.pipeline")
    path = factory.mktemp(f"model_{name}") / name
    pipeline.Pipeline.random("tiny", seed=seed).save(path)
    return path


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny random model saved as a checkpoint folder, as a worker loads it with --model."""
    return _random_model(tmp_path_factory, "tiny", seed=0)


@pytest.fixture(scope="session")
def tiny_model_b(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A second model: the tiny preset with other random weights, in a folder named ``tiny-b``."""
    return _random_model(tmp_path_factory, "tiny-b", seed=1)


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("logs")


@pytest.fixture(scope="module")
def make_stack(redis_server: RedisServer, tiny_model: Path, log_dir: Path) -> Iterator[Callable[..., Stack]]:
    """``make_stack(api_env=None)``: the API on this module's Redis; add workers with ``add_worker``."""
    stacks: list[Stack] = []

    def make(api_env: dict[str, str] | None = None) -> Stack:
        stacks.append(Stack(redis_server, tiny_model, log_dir, api_env))
        return stacks[-1]

    yield make
    for s in stacks:
        s.stop()


@pytest.fixture
def make_client(redis_server: RedisServer) -> Iterator[Callable[..., Any]]:
    """``make(**settings)``: an in-process API (TestClient) on the private redis-server, in a fresh namespace."""
    from fastapi.testclient import TestClient

    from wavediff.server.app import create_app
    from wavediff.server.settings import ServerSettings

    clients: list[TestClient] = []

    def make(**overrides: Any) -> TestClient:
        settings = ServerSettings(**{"redis_url": redis_server.url, "namespace": f"t{secrets.token_hex(4)}",
                                     **overrides})
        client = TestClient(create_app(settings), raise_server_exceptions=False)
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for c in clients:
        c.__exit__(None, None, None)
