"""API settings: a dataclass filled from ``WAVEDIFF_*`` environment variables, overridden by CLI flags.

(pydantic-settings is not a dependency; the handful of fields below do not need it.)
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from wavediff.worker.protocol import DEFAULT_REDIS_URL, env_value, redis_options


@dataclass
class ServerSettings:
    redis_url: str = DEFAULT_REDIS_URL  # redis:// or rediss:// (TLS); may hold USER:PASSWORD@ and ?ssl_ca_certs=
    redis_ca: str | None = None  # CA file that signed a rediss:// server's certificate
    redis_username: str | None = None  # ACL user, where the URL names none
    redis_password: str | None = field(default=None, repr=False)  # where the URL has none (e.g. from a Secret)
    namespace: str = "wavediff"
    api_key: str | None = None  # when set, /v1/* needs "Authorization: Bearer <key>"
    max_upload_mb: float = 32.0
    max_queue: int = 256  # queued (not yet running) jobs; beyond, POST answers 429
    retry_after_s: int = 5
    job_ttl: int = 86400  # seconds a job's state is kept
    cors_origins: list[str] = field(default_factory=list)  # closed by default
    sse_poll_s: float = 0.25
    sse_keepalive_s: float = 15.0
    redis_timeout_s: float = 2.0  # a dead Redis answers 503 after this, not a hung request
    body_idle_timeout_s: float = 30.0  # a request body that stops arriving this long gets a 408
    rate_limit_per_s: float = 0.0  # requests per second per client on /v1 routes; 0 = off (server.ratelimit)
    rate_limit_burst: int = 0  # bucket size; 0 = twice the rate
    head_timeout_s: float = 10.0  # a request head must arrive within this (slowloris), see server.http_protocol
    # Models known before any worker announces one (names; `serve --model`): jobs for them are accepted
    # and wait. The default is the model of a job that names none; unset, see server.catalog.
    models: list[str] = field(default_factory=list)
    default_model: str | None = None

    @classmethod
    def from_env(cls, **overrides: Any) -> ServerSettings:
        values: dict[str, Any] = {}
        for f in fields(cls):
            if f.name == "cors_origins":
                raw = env_value("cors_origins", "")
                values[f.name] = [o.strip() for o in raw.split(",") if o.strip()] if raw else []
            elif f.name == "models":
                values[f.name] = []  # from `serve --model` (its variable is WAVEDIFF_MODEL), never WAVEDIFF_MODELS
            else:
                values[f.name] = env_value(f.name, f.default)
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    def redis_options(self) -> dict[str, Any]:
        """``Redis.from_url`` keyword arguments for the credentials and CA given outside the URL."""
        return redis_options(self.redis_url, self.redis_ca, self.redis_username, self.redis_password)

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 2**20)
