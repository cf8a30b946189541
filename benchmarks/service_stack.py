"""The real service for the end-to-end benchmarks: a private redis-server and the API in a subprocess,
and worker processes started against them (run from outside the checkout: they import the installed
package)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import httpx

from wavediff.server.embedded import RedisServer, free_port, ready_workers, worker_command

RUN_DIR = tempfile.gettempdir()


class ApiStack(NamedTuple):
    redis_url: str
    api_url: str
    api_pid: int


@contextmanager
def api_stack(api_args: Sequence[str] = (), redis_fsync: str | None = None,
              launcher: Sequence[str] = ("-m", "wavediff.server")) -> Iterator[ApiStack]:
    """A private redis-server and an API answering /healthz; torn down after. ``api_args`` go to ``wavediff
    serve`` (e.g. ``--http-parser h11``). ``redis_fsync``: Redis keeps an append-only file with this
    appendfsync, as the embedded serve does (``always``); None: nothing on disk. ``launcher``: what follows
    ``python`` to start serve (a benchmark's ``-c`` wrapper around it)."""
    redis = RedisServer(appendonly=redis_fsync is not None, fsync=redis_fsync or "always").start()
    port = free_port()
    api = subprocess.Popen([sys.executable, *launcher, "--redis-url", redis.url, "--port", str(port),
                            "--log-level", "warning", *api_args], cwd=RUN_DIR, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    api_url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(100):
            try:
                httpx.get(f"{api_url}/healthz", timeout=1)
                break
            except httpx.TransportError:
                time.sleep(0.1)
        yield ApiStack(redis.url, api_url, api.pid)
    finally:
        api.terminate()
        api.wait(timeout=30)
        redis.stop()


@contextmanager
def worker(redis_url: str, model: str | None, extra: Sequence[str], log: Path,
           device: str = "cpu", nice: int = 0, idle: bool = False) -> Iterator[subprocess.Popen]:
    """One worker process, yielded once it has its model loaded; terminated (drained) after. ``nice``
    lowers its CPU priority, ``idle`` runs it under SCHED_IDLE (a deployment's choices for a CPU-bound worker
    beside its API)."""
    prefix = (["chrt", "--idle", "0"] if idle else []) + (["nice", "-n", str(nice)] if nice else [])
    with log.open("ab") as out:
        proc = subprocess.Popen(prefix + worker_command(redis_url, model, device, list(extra)), cwd=RUN_DIR,
                                stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 600
        while ready_workers(redis_url) < 1:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"worker did not start; see {log}")
            time.sleep(0.2)
        yield proc
    finally:
        proc.terminate()
        proc.wait(timeout=60)
