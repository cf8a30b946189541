"""The embedded default of ``wavediff serve``: a private ``redis-server`` and worker subprocesses.

The embedded mode runs the very code path of a deployment (API -> Redis stream -> worker process),
just on one machine: the queue is a throwaway redis-server on a free port (temp dir, no persistence)
and each worker is ``python -m wavediff.worker`` (a subprocess, so the API process never imports torch).
"""

from __future__ import annotations

import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import redis

from wavediff.worker.protocol import Keys, decoded

log = logging.getLogger("wavediff.embedded")


class EmbeddedError(RuntimeError):
    """The embedded queue or worker could not start; the message says what to do."""


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class RedisServer:
    """A ``redis-server`` child process: no persistence, loopback only, its own temp dir."""

    port: int = 0
    workdir: Path | None = None
    proc: subprocess.Popen[bytes] | None = None
    _tmp: tempfile.TemporaryDirectory[str] | None = field(default=None, repr=False)

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self, timeout: float = 10.0) -> RedisServer:
        binary = shutil.which("redis-server")
        if binary is None:
            raise EmbeddedError("redis-server is not installed, and `wavediff serve` without --redis-url "
                                "needs it for its embedded queue: install it (apt-get install redis-server, "
                                "or brew install redis), or pass --redis-url redis://HOST:PORT/0")
        if self.workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="wavediff-redis-")
            self.workdir = Path(self._tmp.name)
        self.port = self.port or free_port()
        self.proc = subprocess.Popen(
            [binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
             "--dir", str(self.workdir), "--protected-mode", "yes"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        client = redis.Redis(port=self.port, socket_connect_timeout=0.5)
        deadline = time.monotonic() + timeout
        while True:
            try:
                client.ping()
                return self
            except redis.ConnectionError:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
                    self.stop()
                    msg = f"redis-server did not start on port {self.port}: {err[-500:]}"
                    raise EmbeddedError(msg) from None
                time.sleep(0.05)
            finally:
                client.close()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._tmp is not None:  # a restart (same port) gets a fresh temp dir
            self._tmp.cleanup()
            self._tmp = None
            self.workdir = None


def worker_command(redis_url: str, model: str | None = None, device: str = "cpu",
                   extra: Sequence[str] = ()) -> list[str]:
    """``python -m wavediff.worker ...`` for the current interpreter."""
    cmd = [sys.executable, "-m", "wavediff.worker", "--redis-url", redis_url, "--device", device]
    if model:
        cmd += ["--model", str(model)]
    return cmd + list(extra)


def ready_workers(redis_url: str, namespace: str = "wavediff") -> int:
    """How many live workers report a loaded model (what /readyz checks)."""
    keys, client = Keys(namespace), redis.Redis.from_url(redis_url, socket_connect_timeout=1)
    try:
        ids = client.smembers(keys.workers)
        return sum(client.hget(keys.worker(decoded(i) or ""), "state") == b"ready" for i in ids)
    finally:
        client.close()


class EmbeddedQueue:
    """Context manager: redis-server + ``n_workers`` supervised worker subprocesses.

    A worker that dies is restarted (its job is reclaimed by the new one); a worker that exits during
    start-up (missing model, bad device) aborts the whole thing with its message.
    """

    def __init__(self, model: str | None = None, device: str = "cpu", n_workers: int = 1,
                 worker_args: Sequence[str] = (), namespace: str = "wavediff") -> None:
        self.redis = RedisServer()
        self.model, self.device, self.n_workers = model, device, n_workers
        self.worker_args = [*worker_args, "--namespace", namespace]
        self.namespace = namespace
        self.workers: list[subprocess.Popen[bytes]] = []
        self._stopping = threading.Event()
        self._supervisor: threading.Thread | None = None

    @property
    def url(self) -> str:
        return self.redis.url

    def _spawn(self) -> subprocess.Popen[bytes]:
        cmd = worker_command(self.url, self.model, self.device, self.worker_args)
        return subprocess.Popen(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def start(self, ready_timeout: float = 600.0) -> EmbeddedQueue:
        self.redis.start()
        try:
            self.workers = [self._spawn() for _ in range(self.n_workers)]
            deadline = time.monotonic() + ready_timeout
            while ready_workers(self.url, self.namespace) < self.n_workers:
                dead = [w for w in self.workers if w.poll() is not None]
                if dead:
                    raise EmbeddedError(f"the worker exited during start-up (code {dead[0].returncode}); "
                                        "see its message above")
                if time.monotonic() > deadline:
                    raise EmbeddedError(f"no worker was ready after {ready_timeout:.0f} s")
                time.sleep(0.2)
        except BaseException:
            self.stop()
            raise
        self._supervisor = threading.Thread(target=self._supervise, name="worker-supervisor", daemon=True)
        self._supervisor.start()
        return self

    def _supervise(self) -> None:
        while not self._stopping.wait(1.0):
            for i, w in enumerate(self.workers):
                if w.poll() is not None and not self._stopping.is_set():
                    log.warning("embedded worker exited with code %s; restarting it", w.returncode)
                    self.workers[i] = self._spawn()

    def stop(self, drain_timeout: float = 30.0) -> None:
        """SIGTERM the workers (they finish or hand back their job), then stop Redis."""
        self._stopping.set()
        for w in self.workers:
            if w.poll() is None:
                w.send_signal(signal.SIGTERM)
        for w in self.workers:
            try:
                w.wait(timeout=drain_timeout)
            except subprocess.TimeoutExpired:
                w.kill()
                w.wait()
        self.redis.stop()

    def __enter__(self) -> EmbeddedQueue:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
