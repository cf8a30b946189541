"""``wavediff worker``: one long-lived process that loads its model (or models) once and consumes jobs from Redis."""

from __future__ import annotations

import logging

import typer


def register(app: typer.Typer) -> None:
    app.command("worker")(worker_cmd)


def worker_cmd(
    redis_url: str | None = typer.Option(None, "--redis-url", envvar="WAVEDIFF_REDIS_URL",
                                         help="Redis holding the queue (default redis://127.0.0.1:6379/0); "
                                              "rediss://USER:PASSWORD@HOST:PORT/0 for TLS and AUTH (or "
                                              "WAVEDIFF_REDIS_USERNAME and WAVEDIFF_REDIS_PASSWORD). A wrong "
                                              "password or an untrusted certificate exits with code 2."),
    redis_ca: str | None = typer.Option(None, "--redis-ca", envvar="WAVEDIFF_REDIS_CA", metavar="PATH",
                                        help="CA file that signed a rediss:// server's certificate (or "
                                             "?ssl_ca_certs=PATH in the URL)."),
    model: list[str] | None = typer.Option(None, "--model", envvar="WAVEDIFF_MODEL", metavar="NAME|PATH",
                                           help="NAME (a bundled model) or PATH (a model folder); the bundled "
                                                "chair model if unset. The worker serves only this model's jobs. "
                                                "Repeat it to serve several models from one process (one batch "
                                                "at a time; a batch never mixes models)."),
    device: str = typer.Option("cpu", "--device", envvar="WAVEDIFF_DEVICE", help="cpu or cuda[:N]."),
    max_batch: int = typer.Option(8, "--max-batch", min=1, help="Shapes sampled together."),
    precision: str | None = typer.Option(None, "--precision", envvar="WAVEDIFF_PRECISION",
                                         help="auto (default: bf16 where the model's drift was measured "
                                              "negligible and the CPU has AMX / AVX-512 BF16, else fp32), fp32 "
                                              "bf16, or fp16 (CUDA only)."),
    threads: int | None = typer.Option(None, "--threads", min=1, envvar="WAVEDIFF_THREADS",
                                       help="Torch CPU threads (default: torch's choice)."),
    max_wait_ms: int = typer.Option(50, "--max-wait-ms", min=0, help="How long a batch waits to fill."),
    namespace: str = typer.Option("wavediff", "--namespace", envvar="WAVEDIFF_NAMESPACE",
                                  help="Redis key prefix (must match the API's)."),
    heartbeat_ms: int | None = typer.Option(None, "--heartbeat-ms", min=50),
    reclaim_idle_ms: int | None = typer.Option(None, "--reclaim-idle-ms", min=150,
                                               help="Idle ms after which a dead worker's job is re-run."),
    max_deliveries: int | None = typer.Option(None, "--max-deliveries", min=1,
                                              help="Attempts before a job fails as worker_lost."),
    result_ttl: int | None = typer.Option(None, "--result-ttl", min=1, help="Seconds results are kept."),
    drain_timeout: float | None = typer.Option(None, "--drain-timeout", help="Seconds a SIGTERM waits for "
                                               "the running batch before handing it back."),
    heartbeat_file: str | None = typer.Option(None, "--heartbeat-file", help="Touched on every heartbeat."),
    formats: str | None = typer.Option(None, "--formats",
                                       help="Formats stored per shape besides the job's own, comma-separated "
                                            "(default glb; glb,obj,ply,stl,off stores every format)."),
    job_timeout: float | None = typer.Option(None, "--job-timeout", min=0, envvar="WAVEDIFF_JOB_TIMEOUT_S",
                                             help="Wall-clock seconds a job may run (default 600; 0 = no limit)."),
    mesh_timeout: float | None = typer.Option(None, "--mesh-timeout", min=0, envvar="WAVEDIFF_MESH_TIMEOUT_S",
                                              help="Seconds to convert one uploaded mesh (default 120)."),
    mesh_memory: float | None = typer.Option(None, "--mesh-memory-mb", min=0, envvar="WAVEDIFF_MESH_MEMORY_MB",
                                             help="Memory budget of the upload sandbox in MB (default 4096; "
                                                  "0 = no cap)."),
    mesh_sandbox: bool | None = typer.Option(None, "--mesh-sandbox/--no-mesh-sandbox",
                                             help="Convert uploads in a child process with those budgets "
                                                  "(default on)."),
    log_level: str = typer.Option("info", "--log-level"),
) -> None:
    """Consume jobs: generate and invert shapes, with dynamic batching of compatible jobs."""
    from wavediff.worker.service import Worker
    from wavediff.worker.settings import WorkerSettings
    from wavediff.worker.shared import SharedWorker

    logging.basicConfig(level=log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        settings = WorkerSettings.from_env(
            redis_url=redis_url, redis_ca=redis_ca, model=model[0] if model else None, device=device, threads=threads,
            max_batch=max_batch, precision=precision, max_wait_ms=max_wait_ms,
            namespace=namespace, heartbeat_ms=heartbeat_ms, reclaim_idle_ms=reclaim_idle_ms,
            max_deliveries=max_deliveries, result_ttl=result_ttl, drain_timeout_s=drain_timeout,
            heartbeat_file=heartbeat_file, formats=formats, job_timeout_s=job_timeout, mesh_timeout_s=mesh_timeout,
            mesh_memory_mb=mesh_memory, mesh_sandbox=mesh_sandbox)
        runner = SharedWorker(settings, list(model)) if model and len(model) > 1 else Worker(settings)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    raise typer.Exit(runner.run())
