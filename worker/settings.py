"""Worker settings: a dataclass filled from ``WAVEDIFF_*`` environment variables, overridden by CLI flags."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from wavediff.client.formats import EXPORT_FORMATS
from wavediff.worker.protocol import DEFAULT_REDIS_URL, env_value, redis_options


@dataclass
class WorkerSettings:
    redis_url: str = DEFAULT_REDIS_URL  # redis:// or rediss:// (TLS); may hold USER:PASSWORD@ and ?ssl_ca_certs=
    redis_ca: str | None = None  # CA file that signed a rediss:// server's certificate
    redis_username: str | None = None  # ACL user, where the URL names none
    redis_password: str | None = field(default=None, repr=False)  # where the URL has none (e.g. from a Secret)
    namespace: str = "wavediff"
    model: str | None = None  # a bundled model's name or a model folder; None = the bundled default
    device: str = "cpu"
    threads: int = 0  # torch CPU threads; 0 = torch's default
    detail_backend: str = "torch"
    precision: str = "auto"  # auto (the model's measured default where bf16 is fast), fp32 or bf16
    max_batch: int = 8  # shapes sampled together
    max_wait_ms: int = 50  # how long a batch waits for compatible jobs
    heartbeat_ms: int = 2000
    reclaim_idle_ms: int = 30000  # an entry idle this long belongs to a dead worker
    max_deliveries: int = 3  # attempts before a job is dead-lettered as worker_lost
    result_ttl: int = 3600
    job_ttl: int = 86400
    max_result_mb: float = 64.0
    # Stored per shape besides the job's own format. Only GLB by default: all five formats are 8.8x GLB's bytes
    # in Redis, and OBJ and OFF text take 40 ms a chair each to write (benchmarks/bench_export.py).
    formats: str = "glb"
    drain_timeout_s: float = 60.0  # after SIGTERM, how long the current batch may run before hand-back
    heartbeat_file: str | None = None  # touched every heartbeat, for container health checks
    poll_ms: int = 1000  # blocking read time; bounds how fast a stop request is noticed
    job_timeout_s: float = 600.0  # wall-clock limit per job from its start; 0 = none
    mesh_sandbox: bool = True  # convert uploads in a child process with the two budgets below
    mesh_timeout_s: float = 120.0  # per uploaded mesh (parse + TSDF); 0 = only the job timeout
    mesh_memory_mb: float = 4096.0  # address space of the sandbox child; 0 = no cap

    @classmethod
    def from_env(cls, **overrides: Any) -> WorkerSettings:
        values = {f.name: env_value(f.name, f.default) for f in fields(cls)}
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values).validated()

    def validated(self) -> WorkerSettings:
        self.model = self.model or None  # an empty WAVEDIFF_MODEL means the bundled model
        self.redis_options()  # a CA file with a plain redis:// URL is a mistake: say so before loading
        if self.max_batch < 1:
            raise ValueError("max_batch must be at least 1")
        if self.reclaim_idle_ms < 3 * self.heartbeat_ms:
            raise ValueError("reclaim_idle_ms must be at least 3x heartbeat_ms, or live jobs get reclaimed")
        if self.max_deliveries < 1:
            raise ValueError("max_deliveries must be at least 1")
        if min(self.job_timeout_s, self.mesh_timeout_s, self.mesh_memory_mb) < 0:
            raise ValueError("job_timeout_s, mesh_timeout_s and mesh_memory_mb must be >= 0 (0 = no limit)")
        if self.precision not in ("auto", "fp32", "bf16", "fp16"):
            raise ValueError(f"precision must be auto, fp32, bf16 or fp16 (CUDA), not {self.precision!r}")
        unknown = set(self.format_list) - set(EXPORT_FORMATS)
        if unknown:
            raise ValueError(f"unknown formats {sorted(unknown)}; choose from {', '.join(EXPORT_FORMATS)}")
        return self

    def redis_options(self) -> dict[str, Any]:
        """``Redis.from_url`` keyword arguments for the credentials and CA given outside the URL."""
        return redis_options(self.redis_url, self.redis_ca, self.redis_username, self.redis_password)

    @property
    def format_list(self) -> list[str]:
        return [f.strip().lower() for f in self.formats.split(",") if f.strip()]

    @property
    def worker_ttl_ms(self) -> int:
        """A worker missing three heartbeats is dead for /readyz and the fleet metrics."""
        return 3 * self.heartbeat_ms
