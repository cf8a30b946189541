"""``wavediff serve``: the HTTP API; with no ``--redis-url`` also an embedded queue and workers (one set per
served model).

Imports nothing heavy at module level, so ``wavediff --help`` stays instant.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:
    from wavediff.server.settings import ServerSettings

SHUTDOWN_GRACE_S = 5  # after a stop signal, how long open requests (event streams) may go on
FSYNC_POLICIES = ("always", "everysec")  # embedded Redis's appendfsync (docs/reliability.md, Durability)
WORKER_NICE = 19  # embedded workers' niceness (docs/reliability.md, Load: the API's p99 with and without)
LOOPS = ("auto", "uvloop", "asyncio")  # uvicorn's event loops (auto: uvloop where installed)


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_cmd)


def serve_cmd(
    host: str = typer.Option("127.0.0.1", "--host", envvar="WAVEDIFF_HOST", help="Bind address."),
    port: int = typer.Option(8000, "--port", envvar="WAVEDIFF_PORT"),
    redis_url: str | None = typer.Option(
        None, "--redis-url", envvar="WAVEDIFF_REDIS_URL",
        help="Queue in this Redis and only enqueue (run `wavediff worker` beside it). Unset: start a "
             "private redis-server and a worker subprocess (the embedded default). rediss://USER:PASSWORD@HOST:"
             "PORT/0 for TLS and AUTH (or WAVEDIFF_REDIS_USERNAME and WAVEDIFF_REDIS_PASSWORD)."),
    redis_ca: str | None = typer.Option(
        None, "--redis-ca", envvar="WAVEDIFF_REDIS_CA", metavar="PATH",
        help="CA file that signed a rediss:// server's certificate (or ?ssl_ca_certs=PATH in the URL)."),
    model: list[str] = typer.Option(
        [], "--model", envvar="WAVEDIFF_MODEL", metavar="NAME|PATH",
        help="A model to serve, NAME (bundled) or PATH (a model folder); repeatable. Embedded: workers for "
             "each (default: every bundled model). With --redis-url: models known before their workers "
             "announce them. The first is the default model."),
    default_model: str | None = typer.Option(
        None, "--default-model", envvar="WAVEDIFF_DEFAULT_MODEL", metavar="NAME",
        help="The model of jobs that name none (default: the first --model, else the only known model)."),
    device: str = typer.Option("cpu", "--device", envvar="WAVEDIFF_DEVICE", help="Embedded workers' device."),
    workers: int = typer.Option(1, "--workers", min=1, help="Embedded worker processes per model (with "
                                                           "--shared-worker: processes serving every model)."),
    shared_worker: bool = typer.Option(
        True, "--shared-worker/--worker-per-model", envvar="WAVEDIFF_SHARED_WORKER",
        help="Embedded, several models: one worker process serves them all, one batch at a time, in a fraction "
             "of the memory (docs/measurements.md#memory), or a process per model, whose batches of different "
             "models run side by side."),
    api_key: str | None = typer.Option(None, "--api-key", envvar="WAVEDIFF_API_KEY",
                                       help="Require 'Authorization: Bearer KEY' on /v1."),
    max_upload_mb: float | None = typer.Option(None, "--max-upload-mb", min=0.001, help="Default 32."),
    max_queue: int | None = typer.Option(None, "--max-queue", min=1,
                                         help="Queued jobs before 429; default 256."),
    cors_origin: list[str] = typer.Option([], "--cors-origin", help="Allowed CORS origin (repeatable)."),
    namespace: str | None = typer.Option(None, "--namespace", envvar="WAVEDIFF_NAMESPACE",
                                         help="Redis key prefix (default wavediff)."),
    drain_timeout: float = typer.Option(
        60.0, "--drain-timeout", min=0.0, envvar="WAVEDIFF_DRAIN_TIMEOUT",
        help="Embedded: seconds the workers get on SIGTERM/SIGINT to finish or hand back their jobs before "
             "they are killed; every child is gone within this (plus 5 s)."),
    data_dir: str | None = typer.Option(
        None, "--data-dir", envvar="WAVEDIFF_DATA_DIR",
        help="Embedded: Redis's directory (its append-only file), kept across restarts of serve. Default: a "
             "temp dir removed at exit."),
    redis_fsync: str = typer.Option(
        "always", "--redis-fsync", envvar="WAVEDIFF_REDIS_FSYNC",
        help="Embedded: Redis's appendfsync. always: no accepted job is lost when redis-server is killed; "
             "everysec: Redis's default, which can lose the last second or two of them."),
    worker_nice: int = typer.Option(
        WORKER_NICE, "--worker-nice", min=0, max=19, envvar="WAVEDIFF_WORKER_NICE",
        help="Embedded: the workers' CPU niceness, so the API answers first on a busy host (0: none)."),
    http_parser: str = typer.Option(
        "auto", "--http-parser", envvar="WAVEDIFF_HTTP_PARSER",
        help="uvicorn's HTTP parser: auto (httptools where installed, as with the server extra), httptools or "
             "h11 (pure Python)."),
    loop: str = typer.Option(
        "auto", "--loop", envvar="WAVEDIFF_LOOP",
        help="The event loop: auto (uvloop where installed, as with the server extra), uvloop or asyncio."),
    log_level: str = typer.Option("info", "--log-level"),
) -> None:
    """Serve the HTTP API (the browser UI at /, API docs at /docs)."""
    try:
        import uvicorn

        from wavediff.server.app import create_app
        from wavediff.server.embedded import EmbeddedError, EmbeddedQueue, bundled_models
        from wavediff.server.http_protocol import PARSERS, protocol_with
        from wavediff.server.settings import ServerSettings
    except ImportError as exc:  # the light install has the SDK only
        hint = f"the server needs its extras: pip install 'wavediff[server]' ({exc})"
        raise typer.BadParameter(hint) from exc

    if redis_fsync not in FSYNC_POLICIES:
        raise typer.BadParameter(f"{redis_fsync!r} is not one of {', '.join(FSYNC_POLICIES)}",
                                 param_hint="--redis-fsync")
    for value, choices, package, hint in ((http_parser, PARSERS, "httptools", "--http-parser"),
                                          (loop, LOOPS, "uvloop", "--loop")):
        if value not in choices:
            raise typer.BadParameter(f"{value!r} is not one of {', '.join(choices)}", param_hint=hint)
        if value == package and importlib.util.find_spec(package) is None:
            raise typer.BadParameter(f"{package} is not installed (pip install {package})", param_hint=hint)
    logging.basicConfig(level=log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    served = [m for m in model if m] or ([] if redis_url else bundled_models())  # an empty WAVEDIFF_MODEL: none
    names = served_names(served, default_model)
    overrides = {"api_key": api_key, "max_upload_mb": max_upload_mb, "max_queue": max_queue,
                 "namespace": namespace, "cors_origins": cors_origin or None, "models": names or None,
                 "default_model": default_model or (names[0] if names else None)}

    def run(url: str, on_exit_signal: Callable[[], None] | None = None) -> None:
        settings = ServerSettings.from_env(**overrides, redis_url=url, redis_ca=redis_ca)
        if on_exit_signal is not None:  # embedded: its own password-less loopback Redis, whatever the env says
            settings.redis_ca = settings.redis_username = settings.redis_password = None
        else:
            check_redis(settings)
        # keep-alive longer than clients' idle expiry (httpx: 5 s), so the server never closes a
        # connection at the moment a client reuses it; open event streams are closed after
        # SHUTDOWN_GRACE_S of a stop, or one SSE client would hold the shutdown until its job ends
        app = create_app(settings)
        config = uvicorn.Config(app, host=host, port=port, log_level=log_level.lower(),
                                timeout_keep_alive=30, timeout_graceful_shutdown=SHUTDOWN_GRACE_S,
                                http=protocol_with(settings.head_timeout_s, http_parser), loop=loop)

        class Server(uvicorn.Server):
            """Tells serve of a stop signal at once (uvicorn's handler only sets a flag, and re-raises the
            signal after its own shutdown)."""

            def handle_exit(self, sig: int, frame: Any) -> None:
                app.state.stopping = True  # open event streams end; their clients fall back to polling
                if on_exit_signal is not None:
                    on_exit_signal()
                super().handle_exit(sig, frame)

        Server(config).run()

    if redis_url:
        run(redis_url)
        return
    if default_model and default_model not in names:
        raise typer.BadParameter(f"--default-model {default_model!r} is none of the served models "
                                 f"({', '.join(names)})")
    loading = ", ".join(names) or "the bundled model"
    typer.echo(f"no --redis-url: starting an embedded redis-server and workers (loading {loading}...)")
    embedded = EmbeddedQueue(models=served or [None], device=device, n_workers=workers,
                             namespace=namespace or os.environ.get("WAVEDIFF_NAMESPACE") or "wavediff",
                             drain_timeout=drain_timeout, data_dir=Path(data_dir) if data_dir else None,
                             worker_nice=worker_nice, redis_fsync=redis_fsync, shared=shared_worker)
    # uvicorn re-raises the SIGTERM it handled once it has shut down; make that an exception so the
    # `finally` below still stops the embedded worker and redis-server (SIGINT already is one).
    signal.signal(signal.SIGTERM, _exit_cleanly)
    try:
        embedded.start()
    except EmbeddedError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from exc
    try:
        typer.echo(f"embedded queue at {embedded.url}; API on http://{host}:{port} (UI: /, docs: /docs)")
        run(embedded.url, on_exit_signal=embedded.begin_stop)  # workers drain while the API closes
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):  # the stop below is bounded; a second signal waits for it
            signal.signal(sig, signal.SIG_IGN)
        embedded.stop()


def served_names(models: list[str], default_model: str | None) -> list[str]:
    """The names of ``--model`` values (their folders' names), refused when two collide or one cannot name
    a model (it is part of Redis keys)."""
    from wavediff.client.contract import is_model_name
    from wavediff.worker.protocol import model_name

    names = [model_name(m) for m in models]
    bad = [n for n in [*names, *([default_model] if default_model else [])] if not is_model_name(n)]
    if bad:
        raise typer.BadParameter(f"{bad[0]!r} cannot name a model: 1-64 letters, digits, '.', '_' or '-'")
    if len(set(names)) < len(names):
        raise typer.BadParameter(f"two --model values have the same name ({', '.join(names)}); a model's name "
                                 "is its folder's name")
    return names


def check_redis(settings: ServerSettings) -> None:
    """Validate the Redis options, and say in one line on stderr when Redis refuses the API for good (wrong
    password, untrusted certificate): the API still starts, as it does while Redis is down, and its
    /readyz answers 503 with the same reason until the settings are fixed."""
    import redis

    from wavediff.worker.protocol import redis_setup_problem

    try:
        options = settings.redis_options()
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--redis-ca") from exc
    client = redis.Redis.from_url(settings.redis_url, socket_connect_timeout=settings.redis_timeout_s,
                                  socket_timeout=settings.redis_timeout_s, **options)
    try:
        client.ping()
    except redis.RedisError as exc:
        problem = redis_setup_problem(exc, settings.redis_url)
        if problem:
            typer.echo(f"error: {problem} (/readyz answers 503 until this is fixed)", err=True)
    finally:
        client.close()


def _exit_cleanly(signum: int, _frame: Any) -> None:
    raise SystemExit(0)


