"""The embedded default of ``wavediff serve``: a private ``redis-server`` and worker subprocesses, one set
per served model.

The embedded mode runs the very code path of a deployment (API -> Redis stream -> worker process),
just on one machine: the queue is a private redis-server on a free port, with an append-only file in its
own directory, and each worker is ``python -m wavediff.worker --model NAME|PATH`` (a subprocess, so the
API process never imports torch). Both are supervised: a redis-server that dies is restarted on the same
port and data (queued and running jobs survive it), a worker that dies is restarted with its model.
"""

from __future__ import annotations

import importlib.util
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
from urllib.parse import quote

import redis

from wavediff.worker.protocol import DEFAULT_MODEL, Keys, decoded, die_with_parent, model_name

log = logging.getLogger("wavediff.embedded")


class EmbeddedError(RuntimeError):
    """The embedded queue or worker could not start; the message says what to do."""


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


# Credentials and CA of an external Redis: never meant for the embedded one, which has neither.
EXTERNAL_REDIS_ENV = ("WAVEDIFF_REDIS_CA", "WAVEDIFF_REDIS_USERNAME", "WAVEDIFF_REDIS_PASSWORD")


@dataclass(frozen=True)
class RedisTLS:
    """PEM files of a TLS-only redis-server (its ``tls-port``; no plain port): the server's certificate and
    key, and the CA that signed it, which clients are told to trust (``?ssl_ca_certs=`` in :attr:`RedisServer.url`).
    With ``client_cert`` and ``client_key`` (signed by that CA), clients must present a certificate (mutual
    TLS), and :attr:`RedisServer.url` presents that one."""

    cert: Path
    key: Path
    ca: Path
    client_cert: Path | None = None
    client_key: Path | None = None

    @property
    def query(self) -> str:
        """The URL's query: what redis-py needs to trust (and, with mutual TLS, show) certificates."""
        files = [("ssl_ca_certs", self.ca)]
        if self.client_cert and self.client_key:
            files += [("ssl_certfile", self.client_cert), ("ssl_keyfile", self.client_key)]
        return "?" + "&".join(f"{name}={quote(str(path))}" for name, path in files)


@dataclass
class RedisServer:
    """A ``redis-server`` child process, loopback only, in its own directory (a temp dir unless given).

    ``appendonly``: every write goes to an append-only file, and :meth:`restart` brings it back on the same
    port and data. ``fsync`` is its ``appendfsync``: ``always`` (the default) writes and syncs each event-loop
    pass's writes before Redis replies, so an accepted job survives a killed redis-server and a power cut;
    ``everysec`` syncs once a second in the background and, when that sync is slow, postpones the write
    itself by up to 2 s, so a ``kill -9`` can lose jobs already accepted (docs/reliability.md, Durability).
    Without ``appendonly`` (the tests' throwaway servers), nothing is kept on disk.

    ``tls`` serves TLS only (:class:`RedisTLS`); ``password`` turns AUTH on, for the ACL user ``username``
    (with the rules ``acl``; the ``default`` user is then switched off) or, without one, as ``requirepass``.
    They go to a config file in ``workdir``, not the command line, where ``ps`` would show the password.
    :attr:`url` carries all a client needs: ``rediss://USER:PASSWORD@127.0.0.1:PORT/0?ssl_ca_certs=CA``."""

    port: int = 0
    workdir: Path | None = None
    appendonly: bool = False
    fsync: str = "always"
    tls: RedisTLS | None = None
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    acl: str = "~* &* +@all"
    proc: subprocess.Popen[bytes] | None = None
    _tmp: tempfile.TemporaryDirectory[str] | None = field(default=None, repr=False)

    @property
    def url(self) -> str:
        scheme, query = ("rediss", self.tls.query) if self.tls else ("redis", "")
        auth = ""
        if self.password is not None:
            auth = f"{quote(self.username or '', safe='')}:{quote(self.password, safe='')}@"
        return f"{scheme}://{auth}127.0.0.1:{self.port}/0{query}"

    def _config_lines(self) -> list[str]:
        """TLS and AUTH directives (redis.conf syntax), in a file so the password stays off ``ps``."""
        lines = []
        if self.tls is not None:
            lines += [f"tls-port {self.port}", "port 0", f'tls-cert-file "{self.tls.cert}"',
                      f'tls-key-file "{self.tls.key}"', f'tls-ca-cert-file "{self.tls.ca}"',
                      f"tls-auth-clients {'yes' if self.tls.client_cert else 'no'}"]
        if self.password is not None and self.username:
            lines += ["user default off", f"user {self.username} on >{self.password} {self.acl}"]
        elif self.password is not None:
            lines.append(f"requirepass {self.password}")
        return lines

    def start(self, timeout: float = 10.0) -> RedisServer:
        binary = shutil.which("redis-server")
        if binary is None:
            raise EmbeddedError("redis-server is not installed, and `wavediff serve` without --redis-url "
                                "needs it for its embedded queue: install it (apt-get install redis-server, "
                                "or brew install redis), or pass --redis-url redis://HOST:PORT/0")
        if self.workdir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="wavediff-redis-")
            self.workdir = Path(self._tmp.name)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.port = self.port or free_port()
        persistence = ["--appendonly", "yes", "--appendfsync", self.fsync] if self.appendonly \
            else ["--appendonly", "no"]
        config: list[str] = []
        if self._config_lines():
            conf = self.workdir / "wavediff-redis.conf"
            conf.write_text("\n".join(self._config_lines()) + "\n")
            conf.chmod(0o600)
            config = [str(conf)]
        port = [] if self.tls else ["--port", str(self.port)]
        self.proc = subprocess.Popen(
            [binary, *config, *port, "--bind", "127.0.0.1", "--save", "", *persistence,
             "--dir", str(self.workdir), "--protected-mode", "yes"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=die_with_parent)
        client = redis.Redis.from_url(self.url, socket_connect_timeout=0.5)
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

    def restart(self, timeout: float = 10.0) -> RedisServer:
        """Start it again on the same port and directory (after it died): with ``appendonly``, on the same
        data."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        return self.start(timeout)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._tmp is not None:  # a later start (same port) gets a fresh temp dir
            self._tmp.cleanup()
            self._tmp = None
            self.workdir = None


def worker_command(redis_url: str, model: str | Sequence[str | None] | None = None, device: str = "cpu",
                   extra: Sequence[str] = ()) -> list[str]:
    """``python -m wavediff.worker ...`` for the current interpreter; several models: one shared process."""
    cmd = [sys.executable, "-m", "wavediff.worker", "--redis-url", redis_url, "--device", device]
    models = [model] if model is None or isinstance(model, str) else list(model)
    for m in models:
        if m:
            cmd += ["--model", str(m)]
    return cmd + list(extra)


def _slot_name(slot: tuple[str | None, ...]) -> str:
    return "+".join(model_name(m) for m in slot)


def bundled_models() -> list[str]:
    """Names of the models shipped in the package (folders with a ``config.json`` under the numerical
    core's ``weights/``, where ``models.nn.checkpoint.BUNDLED`` lies), found on disk without importing
    the core; the bundled default first."""
    spec = importlib.util.find_spec("wavediff.models")
    folders = [Path(p) / "weights" for p in (spec.submodule_search_locations or [])] if spec else []
    names = sorted({d.name for f in folders if f.is_dir() for d in f.iterdir() if (d / "config.json").is_file()})
    return sorted(names, key=lambda n: n != DEFAULT_MODEL)


def ready_workers(redis_url: str, namespace: str = "wavediff", model: str | None = None) -> int:
    """How many live workers report a loaded model (of ``model``, if given): what /readyz checks."""
    keys, client = Keys(namespace), redis.Redis.from_url(redis_url, socket_connect_timeout=1)
    try:
        ids = client.smembers(keys.workers)
        count = 0
        for i in ids:
            state, served = client.hmget(keys.worker(decoded(i) or ""), ["state", "model"])
            count += state == b"ready" and (model is None or decoded(served) == model)
        return count
    finally:
        client.close()


class EmbeddedQueue:
    """Context manager: redis-server + ``n_workers`` supervised worker subprocesses per model, or with
    ``shared``, ``n_workers`` processes that each serve every model (:mod:`wavediff.worker.shared`).

    ``models`` are ``--model`` values (bundled names or folders), one worker set each; ``None`` in it is
    the worker's own default. A worker that dies is restarted (its job is reclaimed by the new one), and so
    is a redis-server that dies (on the same port and append-only file); a worker that exits during
    start-up (missing model, bad device) aborts the whole thing with its message. ``drain_timeout``: after
    :meth:`begin_stop`, how long workers may finish or hand back their jobs before they are killed.
    ``data_dir``: Redis's directory (default: a temp dir removed at stop); ``redis_fsync``: its appendfsync
    (:class:`RedisServer`). ``worker_nice``: the workers'
    CPU niceness, so that on a shared host the API (which answers in milliseconds) is scheduled before
    the workers' sampling (which takes seconds either way); see docs/reliability.md, Load.
    """

    def __init__(self, models: Sequence[str | None] = (None,), device: str = "cpu", n_workers: int = 1,
                 worker_args: Sequence[str] = (), namespace: str = "wavediff", drain_timeout: float = 60.0,
                 data_dir: Path | None = None, worker_nice: int = 0, redis_fsync: str = "always",
                 shared: bool = False) -> None:
        self.redis = RedisServer(workdir=data_dir, appendonly=True, fsync=redis_fsync)
        self.worker_nice = worker_nice
        self.models, self.device, self.n_workers = list(models), device, n_workers
        self.drain_timeout = drain_timeout
        self.worker_args = [*worker_args, "--namespace", namespace, "--drain-timeout", f"{drain_timeout:g}"]
        self.namespace = namespace
        # the --model values of each worker process: one model each, or (shared) every model in each
        groups = [tuple(self.models)] if shared and len(self.models) > 1 else [(m,) for m in self.models]
        self.slots = [g for g in groups for _ in range(n_workers)]
        self.workers: list[subprocess.Popen[bytes]] = []
        self._stopping = threading.Event()
        self._lock = threading.Lock()  # the supervisor never respawns once a stop has begun
        self._supervisor: threading.Thread | None = None
        self._stop_deadline: float | None = None  # set by the first begin_stop

    @property
    def url(self) -> str:
        return self.redis.url

    def _spawn(self, slot: tuple[str | None, ...]) -> subprocess.Popen[bytes]:
        cmd = worker_command(self.url, slot, self.device, self.worker_args)
        env = {k: v for k, v in os.environ.items() if k not in EXTERNAL_REDIS_ENV}  # its URL says it all
        return subprocess.Popen(cmd, env={**env, "PYTHONUNBUFFERED": "1"}, preexec_fn=self._child_setup)

    def _child_setup(self) -> None:
        die_with_parent()
        if self.worker_nice:
            os.nice(self.worker_nice)

    def _all_ready(self) -> bool:
        return all(ready_workers(self.url, self.namespace, model_name(m)) >= self.n_workers for m in self.models)

    def start(self, ready_timeout: float = 600.0) -> EmbeddedQueue:
        self.redis.start()
        try:
            self.workers = [self._spawn(m) for m in self.slots]
            deadline = time.monotonic() + ready_timeout
            while not self._all_ready():
                dead = [(m, w) for m, w in zip(self.slots, self.workers, strict=True) if w.poll() is not None]
                if dead:
                    slot, w = dead[0]
                    raise EmbeddedError(f"the worker of model {_slot_name(slot)!r} exited during start-up "
                                        f"(code {w.returncode}); see its message above")
                if time.monotonic() > deadline:
                    raise EmbeddedError(f"not every model had a ready worker after {ready_timeout:.0f} s")
                time.sleep(0.2)
        except BaseException:
            self.stop()
            raise
        self._supervisor = threading.Thread(target=self._supervise, name="embedded-supervisor", daemon=True)
        self._supervisor.start()
        return self

    def _supervise(self) -> None:
        while not self._stopping.wait(1.0):
            with self._lock:
                if self._stopping.is_set():
                    return
                if self.redis.proc is not None and self.redis.proc.poll() is not None:
                    log.warning("embedded redis-server exited with code %s; restarting it on its data",
                                self.redis.proc.returncode)
                    try:
                        self.redis.restart()
                    except EmbeddedError as exc:
                        log.error("%s; retrying", exc)
                for i, w in enumerate(self.workers):
                    if w.poll() is not None:
                        log.warning("embedded worker of model %s exited with code %s; restarting it",
                                    _slot_name(self.slots[i]), w.returncode)
                        self.workers[i] = self._spawn(self.slots[i])

    def begin_stop(self) -> None:
        """SIGTERM every worker now (they stop taking jobs, finish or hand back the running one) and start the
        drain clock; :meth:`stop` waits out the rest. Called as soon as serve is asked to stop, so the drain
        runs while the API closes its connections."""
        with self._lock:
            if self._stop_deadline is not None:  # once only: a second SIGTERM would abort the workers' drain
                return
            self._stop_deadline = time.monotonic() + self.drain_timeout + 5.0  # + the hand-back itself
            self._stopping.set()  # the supervisor respawns nothing from now on
            for w in self.workers:
                if w.poll() is None:
                    w.send_signal(signal.SIGTERM)

    def stop(self) -> None:
        """Drain the workers (within ``drain_timeout`` of :meth:`begin_stop`, then SIGKILL), then stop Redis."""
        self.begin_stop()
        assert self._stop_deadline is not None
        for w in self.workers:
            try:
                w.wait(timeout=max(0.0, self._stop_deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("embedded worker %d did not stop within the drain timeout; killing it", w.pid)
                w.kill()
                w.wait()
        self.redis.stop()

    def __enter__(self) -> EmbeddedQueue:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
