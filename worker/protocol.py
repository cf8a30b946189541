"""The Redis job-queue protocol shared by the API and the workers: key layout, job record, fingerprints and
the Lua scripts of every state change. No consumer logic; imports only the contract.

Everything a job is lives in Redis, so the API and the workers may run on different hosts:

==================================  ===================================================================
``{ns}:jobs:{model}``               stream of ``{job: id}`` entries per model, consumer group ``workers``
``{ns}:job:{id}``                   hash: the job's state (status, model, params, progress, ...), TTL job_ttl
``{ns}:job:{id}:input``             uploaded mesh bytes (invert), deleted when the job ends
``{ns}:job:{id}:result:{k}``        hash: format -> file bytes, ``latent`` -> shape code .npz bytes, TTL result_ttl
``{ns}:queued``                     zset id -> created_at of jobs not started, every model: the bound
``{ns}:queued:{model}``             the same for one model: queue positions and depth per model
``{ns}:idem:{sha256}``              Idempotency-Key -> ``id|fingerprint``, TTL job_ttl
``{ns}:models``                     hash model name -> its card (JSON), written by its workers; never expires
``{ns}:workers``                    set of worker ids; ``{ns}:worker:{id}`` hash with a short TTL
``{ns}:metrics`` / ``:metrics:hist`` counters and histogram buckets written by API and workers
``{ns}:dead``                       capped stream of dead-lettered jobs, for inspection
==================================  ===================================================================

Each model has its own stream, and a worker reads only its model's: a job never reaches a worker of
another model, and a dynamic batch never mixes models.

A job's stream entry is acknowledged only after its result (or failure) is stored, in the same
MULTI/EXEC as the state change. A worker heartbeats the entries it holds (XCLAIM JUSTID resets their
idle time); entries of a dead worker go idle and another worker takes them with XAUTOCLAIM. Each
start counts an attempt; past ``max_deliveries`` the job fails as ``worker_lost`` instead of looping.

The API's side is :class:`wavediff.server.store.AsyncJobStore` (redis.asyncio); the workers' is
:class:`wavediff.worker.queue.JobQueue` (blocking redis).
"""


from __future__ import annotations

import hashlib
import json
import os
import signal
import ssl
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import redis

from wavediff.client.contract import JobStatus

GROUP = "workers"
# The model a worker serves with no --model (the folder name of ``models.nn.checkpoint.BUNDLED``; a test
# keeps the two equal), and so the API's default when it knows no model at all.
DEFAULT_MODEL = "chair"
DEFAULT_REDIS_URL = "redis://127.0.0.1:6379/0"
DEFAULT_NAMESPACE = "wavediff"
DEAD_LETTER_MAXLEN = 1000

# Histograms are kept as bucket counters in Redis so that every worker on every host contributes and
# the API renders them for Prometheus. Bounds are shared here by the writers and the reader.
HISTOGRAMS: dict[str, tuple[str, tuple[float, ...]]] = {
    "queue_wait_seconds": ("type", (0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600)),
    "stage_seconds": ("stage", (0.005, 0.01, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120)),
    "batch_size": ("type", (1, 2, 3, 4, 6, 8, 12, 16, 24, 32)),
}


@dataclass(frozen=True)
class Keys:
    """Key layout under one namespace (several deployments may share a Redis)."""

    ns: str = DEFAULT_NAMESPACE

    def stream(self, model: str) -> str:
        """The model's job stream: only that model's workers read it."""
        return f"{self.ns}:jobs:{model}"

    @property
    def queued(self) -> str:
        """Every model's queued jobs: what the queue bound counts."""
        return f"{self.ns}:queued"

    def rate(self, client: str) -> str:
        """A client's token bucket (the API's rate limit)."""
        return f"{self.ns}:rate:{client}"

    def queued_in(self, model: str) -> str:
        """One model's queued jobs: positions (jobs ahead on the same model) and depth per model."""
        return f"{self.ns}:queued:{model}"

    @property
    def models(self) -> str:
        return f"{self.ns}:models"

    @property
    def workers(self) -> str:
        return f"{self.ns}:workers"

    @property
    def metrics(self) -> str:
        return f"{self.ns}:metrics"

    @property
    def hist(self) -> str:
        return f"{self.ns}:metrics:hist"

    @property
    def dead(self) -> str:
        return f"{self.ns}:dead"

    def job(self, job_id: str) -> str:
        return f"{self.ns}:job:{job_id}"

    def input(self, job_id: str) -> str:
        return f"{self.ns}:job:{job_id}:input"

    def result(self, job_id: str, k: int) -> str:
        return f"{self.ns}:job:{job_id}:result:{k}"

    def worker(self, worker_id: str) -> str:
        return f"{self.ns}:worker:{worker_id}"

    def idem(self, key: str) -> str:
        return f"{self.ns}:idem:{hashlib.sha256(key.encode()).hexdigest()}"


def model_name(model: str | None) -> str:
    """The name of the model a ``--model`` value (a bundled model's name, or a folder) serves: the folder's
    name, read without loading anything, so that the API, ``serve`` and the worker agree on it."""
    if model is None:
        return DEFAULT_MODEL
    if PurePath(model).name == model and model not in (".", ".."):
        return model
    return Path(model).expanduser().resolve().name


def decoded(value: bytes | str | None) -> str | None:
    return value.decode() if isinstance(value, bytes) else value


def encoded(value: bytes | str | None) -> bytes | None:
    """A value as bytes (the clients here never decode replies, so it is bytes or None already)."""
    return value.encode() if isinstance(value, str) else value


def json_field(value: bytes | str | None, default: Any) -> Any:
    text = decoded(value)
    if not text:
        return default
    try:
        return json.loads(text)
    except ValueError:
        return default


def float_field(value: bytes | str | None) -> float | None:
    text = decoded(value)
    return float(text) if text else None


def counter_field(job_type: str, status: str, model: str) -> str:
    """``jobs_total|{type}|{status}|{model}`` (the Lua scripts build the same)."""
    return f"jobs_total|{job_type}|{status}|{model}"


def split_counter(field_name: str) -> tuple[str, str, str] | None:
    """``(type, status, model)`` of a jobs_total counter; ``model`` is ``""`` for a counter written before
    jobs had models."""
    kind, *rest = field_name.split("|")
    if kind != "jobs_total" or len(rest) not in (2, 3) or not rest[1]:
        return None
    return rest[0], rest[1], rest[2] if len(rest) == 3 else ""


@dataclass
class JobRecord:
    """A job hash, decoded. ``version`` grows on every change (the SSE stream watches it)."""

    id: str
    type: str
    status: JobStatus
    created_at: float
    params: dict[str, Any]
    model: str | None = None  # None only for a job stored before jobs had models
    started_at: float | None = None
    finished_at: float | None = None
    attempts: int = 0
    worker: str | None = None
    progress: dict[str, Any] | None = None
    stages: list[dict[str, Any]] = field(default_factory=list)  # this attempt's stages, in order, last step each
    timings: dict[str, float] = field(default_factory=dict)
    error: dict[str, str] | None = None
    results: list[dict[str, Any]] = field(default_factory=list)
    batch_size: int | None = None
    cancel_requested: bool = False
    results_expire_at: float | None = None
    version: int = 0

    @classmethod
    def from_hash(cls, h: Mapping[bytes | str, bytes | str]) -> JobRecord | None:
        d = {decoded(k): v for k, v in h.items()}
        if not d.get("id") or not d.get("status"):
            return None
        return cls(
            id=decoded(d["id"]) or "",
            type=decoded(d.get("type")) or "",
            status=JobStatus(decoded(d["status"])),
            created_at=float_field(d.get("created_at")) or 0.0,
            params=json_field(d.get("params"), {}),
            model=decoded(d.get("model")) or None,
            started_at=float_field(d.get("started_at")),
            finished_at=float_field(d.get("finished_at")),
            attempts=int(decoded(d.get("attempts")) or 0),
            worker=decoded(d.get("worker")) or None,
            progress=json_field(d.get("progress"), None),
            stages=json_field(d.get("stages"), []),
            timings=json_field(d.get("timings"), {}),
            error=json_field(d.get("error"), None),
            results=json_field(d.get("results"), []),
            batch_size=int(batch_size) if (batch_size := decoded(d.get("batch_size"))) else None,
            cancel_requested=decoded(d.get("cancel_requested")) == "1",
            results_expire_at=float_field(d.get("results_expire_at")),
            version=int(decoded(d.get("version")) or 0),
        )


def request_fingerprint(job_type: str, params: Mapping[str, Any], payload: bytes | None) -> str:
    """What an Idempotency-Key is bound to: the job type, its options and the upload's digest."""
    digest = hashlib.sha256(json.dumps([job_type, params], sort_keys=True).encode())
    digest.update(hashlib.sha256(payload or b"").digest())
    return digest.hexdigest()


# KEYS: job, input, queued, stream (the model's), idem, metrics, queued_in (the model's)
# ARGV: id, type, params, now, job_ttl, max_queue, payload, use_idem, fingerprint, model
SUBMIT_SCRIPT = """
if ARGV[8] == '1' then
  local prior = redis.call('GET', KEYS[5])
  if prior then return {'existing', prior} end
end
local now = tonumber(ARGV[4])
redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', now - tonumber(ARGV[5]))
redis.call('ZREMRANGEBYSCORE', KEYS[7], '-inf', now - tonumber(ARGV[5]))
if redis.call('ZCARD', KEYS[3]) >= tonumber(ARGV[6]) then return {'full'} end
redis.call('HSET', KEYS[1], 'id', ARGV[1], 'type', ARGV[2], 'status', 'queued', 'params', ARGV[3],
           'created_at', ARGV[4], 'attempts', '0', 'version', '1', 'model', ARGV[10])
redis.call('EXPIRE', KEYS[1], ARGV[5])
if ARGV[7] ~= '' then redis.call('SET', KEYS[2], ARGV[7], 'EX', ARGV[5]) end
redis.call('ZADD', KEYS[3], now, ARGV[1])
redis.call('ZADD', KEYS[7], now, ARGV[1])
redis.call('XADD', KEYS[4], '*', 'job', ARGV[1])
if ARGV[8] == '1' then redis.call('SET', KEYS[5], ARGV[1] .. '|' .. ARGV[9], 'EX', ARGV[5]) end
redis.call('HINCRBY', KEYS[6], 'jobs_total|' .. ARGV[2] .. '|submitted|' .. ARGV[10], 1)
return {'created', ARGV[1]}
"""

# KEYS: job, queued, metrics, input, queued_in (the job's model's)   ARGV: now, error json
CANCEL_SCRIPT = """
local st = redis.call('HGET', KEYS[1], 'status')
if not st then return 'missing' end
if st == 'queued' then
  local id = redis.call('HGET', KEYS[1], 'id')
  redis.call('HSET', KEYS[1], 'status', 'canceled', 'finished_at', ARGV[1], 'error', ARGV[2])
  redis.call('HINCRBY', KEYS[1], 'version', 1)
  redis.call('ZREM', KEYS[2], id)
  redis.call('ZREM', KEYS[5], id)
  redis.call('DEL', KEYS[4])
  local counter = 'jobs_total|' .. redis.call('HGET', KEYS[1], 'type') .. '|canceled|' ..
                  (redis.call('HGET', KEYS[1], 'model') or '')
  redis.call('HINCRBY', KEYS[3], counter, 1)
  return 'canceled'
end
if st == 'running' then
  redis.call('HSET', KEYS[1], 'cancel_requested', '1')
  redis.call('HINCRBY', KEYS[1], 'version', 1)
  return 'canceling'
end
return 'finished:' .. st
"""

# A job as the API shows it, in one round trip: its hash and, while it is queued, the jobs of its model
# ahead of it and the live workers with its model loaded (worker hashes expire with their heartbeat).
# KEYS: job, workers   ARGV: id, prefix of per-model queued sets, prefix of worker hashes
# -> {job hash as a flat list} or {job hash, rank or nil, ready workers}
# It reads keys it is not passed (worker hashes, the model's queued set): one Redis, not Redis Cluster.
VIEW_SCRIPT = """
local h = redis.call('HGETALL', KEYS[1])
local status, model
for i = 1, #h, 2 do
  if h[i] == 'status' then status = h[i + 1] elseif h[i] == 'model' then model = h[i + 1] end
end
if status ~= 'queued' or not model or model == '' then return {h} end
local ready = 0
for _, wid in ipairs(redis.call('SMEMBERS', KEYS[2])) do
  local w = redis.call('HMGET', ARGV[3] .. wid, 'model', 'state')
  if w[1] == model and w[2] == 'ready' then ready = ready + 1 end
end
return {h, redis.call('ZRANK', ARGV[2] .. model, ARGV[1]), ready}
"""

# Progress must never recreate a job hash that expired or vanished with a Redis restart.
# KEYS: job   ARGV: progress json   -> cancel_requested flag, or 'gone'
# It also keeps `stages`: each stage of this attempt in order, with its latest step (late SSE subscribers
# and pollers see the history, not only the current step).
PROGRESS_SCRIPT = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 'gone' end
redis.call('HSET', KEYS[1], 'progress', ARGV[1])
local p = cjson.decode(ARGV[1])
local raw = redis.call('HGET', KEYS[1], 'stages')
local stages = {}
if raw and raw ~= '' then stages = cjson.decode(raw) end
if #stages > 0 and stages[#stages]['stage'] == p['stage'] then stages[#stages] = p else stages[#stages + 1] = p end
redis.call('HSET', KEYS[1], 'stages', cjson.encode(stages))
redis.call('HINCRBY', KEYS[1], 'version', 1)
return redis.call('HGET', KEYS[1], 'cancel_requested') or '0'
"""


def error_json(error_type: str, message: str) -> str:
    return json.dumps({"error": message, "error_type": error_type})


def env_value(name: str, default: Any) -> Any:
    """``WAVEDIFF_<NAME>`` parsed to the type of ``default`` (bools accept 1/true/yes): the API and the
    workers read one deployment's environment the same way."""
    raw = os.environ.get(f"WAVEDIFF_{name.upper()}")
    if raw is None:
        return default
    if isinstance(default, bool):
        return raw.strip().lower() in ("1", "true", "yes", "on")
    if isinstance(default, int):
        return int(raw)
    if isinstance(default, float):
        return float(raw)
    return raw or None if default is None else raw


def redis_options(url: str, ca: str | None = None, username: str | None = None,
                  password: str | None = None) -> dict[str, Any]:
    """Keyword arguments for ``Redis.from_url(url, ...)`` beyond what the URL says, shared by the API and the
    workers: credentials kept out of the URL (``WAVEDIFF_REDIS_USERNAME`` / ``WAVEDIFF_REDIS_PASSWORD``, e.g.
    from a Kubernetes Secret) and the CA file that signed a ``rediss://`` server's certificate
    (``WAVEDIFF_REDIS_CA``). The URL's own ``user:password@`` and ``?ssl_ca_certs=`` win: redis-py lets URL
    options override keyword arguments."""
    options: dict[str, Any] = {}
    if username:
        options["username"] = username
    if password:
        options["password"] = password
    if ca:
        if urlsplit(url).scheme != "rediss":
            raise ValueError(f"a Redis CA file ({ca}) needs a rediss:// (TLS) URL, not {redacted_url(url)}")
        options["ssl_ca_certs"] = ca
    return options


def redacted_url(url: str) -> str:
    """``url`` with its password replaced by ``***``, for logs and error messages."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    user = parts.username or ""
    host = parts.netloc.rpartition("@")[2]
    return urlunsplit(parts._replace(netloc=f"{user}:***@{host}"))


def redis_setup_problem(exc: BaseException, url: str, show_url: bool = True) -> str | None:
    """Why Redis refuses this client for good, in one line (wrong or missing credentials, an ACL that denies
    a command, an untrusted TLS certificate, a TLS/plain mismatch, an unreadable TLS file); ``None`` for an
    outage worth retrying (refused, reset, timed out). A worker exits on the first kind instead of retrying
    it for ever, and the API names it in its 503s (``show_url=False``: the Redis host is not the callers' business)."""
    where = f"Redis at {redacted_url(url)}" if show_url else "Redis"
    cause = exc.__cause__ or exc.__context__
    if isinstance(exc, redis.AuthenticationError):
        return (f"{where} refused this client's credentials ({exc}): give the user and password in the URL "
                "(rediss://USER:PASSWORD@HOST:PORT/0) or as WAVEDIFF_REDIS_USERNAME / WAVEDIFF_REDIS_PASSWORD")
    if isinstance(exc, (redis.exceptions.AuthorizationError, redis.exceptions.NoPermissionError)):
        return f"{where}: its ACL denies this user a command the service needs ({exc}); see docs/kubernetes.md"
    if isinstance(cause, ssl.SSLCertVerificationError):
        return (f"{where} sent a TLS certificate this client does not trust ({cause.verify_message or cause}): "
                "give the CA that signed it as ?ssl_ca_certs=/path/ca.pem in the URL or WAVEDIFF_REDIS_CA")
    if isinstance(cause, ssl.SSLError):
        return f"TLS with {where} failed ({cause}): is that port TLS (rediss://) or plain (redis://)?"
    if isinstance(cause, (FileNotFoundError, PermissionError, IsADirectoryError)) and urlsplit(url).scheme == "rediss":
        return f"cannot read a TLS file for {where} ({cause}): check ssl_ca_certs / WAVEDIFF_REDIS_CA"
    return None


def die_with_parent() -> None:
    """In a child before exec (Linux): SIGTERM it when the process that started it dies, so that a serve
    killed with SIGKILL leaves no worker or redis-server behind. Elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
