"""The Redis job-queue protocol shared by the API and the workers (imports only redis and the contract).

Everything a job is lives in Redis, so the API and the workers may run on different hosts:

==================================  ===================================================================
``{ns}:jobs``                       stream of ``{job: id}`` entries, consumer group ``workers``
``{ns}:job:{id}``                   hash: the job's state (status, params, progress, ...), TTL job_ttl
``{ns}:job:{id}:input``             uploaded mesh bytes (invert), deleted when the job ends
``{ns}:job:{id}:result:{k}``        hash: format -> file bytes, ``latent`` -> shape code .npz bytes, TTL result_ttl
``{ns}:queued``                     zset id -> created_at of jobs not started: positions and the bound
``{ns}:idem:{sha256}``              Idempotency-Key -> ``id|fingerprint``, TTL job_ttl
``{ns}:workers``                    set of worker ids; ``{ns}:worker:{id}`` hash with a short TTL
``{ns}:metrics`` / ``:metrics:hist`` counters and histogram buckets written by API and workers
``{ns}:dead``                       capped stream of dead-lettered jobs, for inspection
==================================  ===================================================================

A job's stream entry is acknowledged only after its result (or failure) is stored, in the same
MULTI/EXEC as the state change. A worker heartbeats the entries it holds (XCLAIM JUSTID resets their
idle time); entries of a dead worker go idle and another worker takes them with XAUTOCLAIM. Each
start counts an attempt; past ``max_deliveries`` the job fails as ``worker_lost`` instead of looping.

The API uses :class:`AsyncJobStore` (redis.asyncio); workers use :class:`JobQueue` (blocking redis).
"""

from __future__ import annotations

import bisect
import contextlib
import hashlib
import json
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import redis
import redis.asyncio as aioredis

from client.contract import JobStatus, parse_handle
from client.errors import IdempotencyConflict, QueueFull, ResultTooLarge

GROUP = "workers"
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

    @property
    def stream(self) -> str:
        return f"{self.ns}:jobs"

    @property
    def queued(self) -> str:
        return f"{self.ns}:queued"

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


def _s(value: bytes | str | None) -> str | None:
    return value.decode() if isinstance(value, bytes) else value


def _json(value: bytes | str | None, default: Any) -> Any:
    text = _s(value)
    if not text:
        return default
    try:
        return json.loads(text)
    except ValueError:
        return default


def _float(value: bytes | str | None) -> float | None:
    text = _s(value)
    return float(text) if text else None


def _counter_field(job_type: str, status: str) -> str:
    return f"jobs_total|{job_type}|{status}"


@dataclass
class JobRecord:
    """A job hash, decoded. ``version`` grows on every change (the SSE stream watches it)."""

    id: str
    type: str
    status: JobStatus
    created_at: float
    params: dict[str, Any]
    started_at: float | None = None
    finished_at: float | None = None
    attempts: int = 0
    worker: str | None = None
    progress: dict[str, Any] | None = None
    timings: dict[str, float] = field(default_factory=dict)
    error: dict[str, str] | None = None
    results: list[dict[str, Any]] = field(default_factory=list)
    batch_size: int | None = None
    cancel_requested: bool = False
    results_expire_at: float | None = None
    version: int = 0

    @classmethod
    def from_hash(cls, h: Mapping[bytes | str, bytes | str]) -> JobRecord | None:
        d = {_s(k): v for k, v in h.items()}
        if not d.get("id") or not d.get("status"):
            return None
        return cls(
            id=_s(d["id"]) or "",
            type=_s(d.get("type")) or "",
            status=JobStatus(_s(d["status"])),
            created_at=_float(d.get("created_at")) or 0.0,
            params=_json(d.get("params"), {}),
            started_at=_float(d.get("started_at")),
            finished_at=_float(d.get("finished_at")),
            attempts=int(_s(d.get("attempts")) or 0),
            worker=_s(d.get("worker")) or None,
            progress=_json(d.get("progress"), None),
            timings=_json(d.get("timings"), {}),
            error=_json(d.get("error"), None),
            results=_json(d.get("results"), []),
            batch_size=int(_s(d["batch_size"])) if _s(d.get("batch_size")) else None,
            cancel_requested=_s(d.get("cancel_requested")) == "1",
            results_expire_at=_float(d.get("results_expire_at")),
            version=int(_s(d.get("version")) or 0),
        )


def request_fingerprint(job_type: str, params: Mapping[str, Any], payload: bytes | None) -> str:
    """What an Idempotency-Key is bound to: the job type, its options and the upload's digest."""
    digest = hashlib.sha256(json.dumps([job_type, params], sort_keys=True).encode())
    digest.update(hashlib.sha256(payload or b"").digest())
    return digest.hexdigest()


# KEYS: job, input, queued, stream, idem, metrics
# ARGV: id, type, params, now, job_ttl, max_queue, payload, use_idem, fingerprint
_SUBMIT = """
if ARGV[8] == '1' then
  local prior = redis.call('GET', KEYS[5])
  if prior then return {'existing', prior} end
end
local now = tonumber(ARGV[4])
redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', now - tonumber(ARGV[5]))
if redis.call('ZCARD', KEYS[3]) >= tonumber(ARGV[6]) then return {'full'} end
redis.call('HSET', KEYS[1], 'id', ARGV[1], 'type', ARGV[2], 'status', 'queued', 'params', ARGV[3],
           'created_at', ARGV[4], 'attempts', '0', 'version', '1')
redis.call('EXPIRE', KEYS[1], ARGV[5])
if ARGV[7] ~= '' then redis.call('SET', KEYS[2], ARGV[7], 'EX', ARGV[5]) end
redis.call('ZADD', KEYS[3], now, ARGV[1])
redis.call('XADD', KEYS[4], '*', 'job', ARGV[1])
if ARGV[8] == '1' then redis.call('SET', KEYS[5], ARGV[1] .. '|' .. ARGV[9], 'EX', ARGV[5]) end
redis.call('HINCRBY', KEYS[6], 'jobs_total|' .. ARGV[2] .. '|submitted', 1)
return {'created', ARGV[1]}
"""

# KEYS: job, queued, metrics, input   ARGV: now, error json
_CANCEL = """
local st = redis.call('HGET', KEYS[1], 'status')
if not st then return 'missing' end
if st == 'queued' then
  redis.call('HSET', KEYS[1], 'status', 'canceled', 'finished_at', ARGV[1], 'error', ARGV[2])
  redis.call('HINCRBY', KEYS[1], 'version', 1)
  redis.call('ZREM', KEYS[2], redis.call('HGET', KEYS[1], 'id'))
  redis.call('DEL', KEYS[4])
  redis.call('HINCRBY', KEYS[3], 'jobs_total|' .. redis.call('HGET', KEYS[1], 'type') .. '|canceled', 1)
  return 'canceled'
end
if st == 'running' then
  redis.call('HSET', KEYS[1], 'cancel_requested', '1')
  redis.call('HINCRBY', KEYS[1], 'version', 1)
  return 'canceling'
end
return 'finished:' .. st
"""

# Progress must never recreate a job hash that expired or vanished with a Redis restart.
# KEYS: job   ARGV: progress json   -> cancel_requested flag, or 'gone'
_PROGRESS = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 'gone' end
redis.call('HSET', KEYS[1], 'progress', ARGV[1])
redis.call('HINCRBY', KEYS[1], 'version', 1)
return redis.call('HGET', KEYS[1], 'cancel_requested') or '0'
"""


def _error_json(error_type: str, message: str) -> str:
    return json.dumps({"error": message, "error_type": error_type})


# --------------------------------------------------------------------------------------------------
# API side
# --------------------------------------------------------------------------------------------------


@dataclass
class MetricsSnapshot:
    counters: dict[str, float]
    hist: dict[str, float]
    queue_depth: int
    in_flight: int
    workers: list[dict[str, Any]]


class AsyncJobStore:
    """What the API does with Redis: submit, read, cancel, fetch results, observe the fleet."""

    def __init__(self, client: aioredis.Redis, keys: Keys | None = None) -> None:
        self.r = client
        self.keys = keys or Keys()
        self._submit = client.register_script(_SUBMIT)
        self._cancel = client.register_script(_CANCEL)

    async def ping(self) -> bool:
        return bool(await self.r.ping())

    async def submit(
        self,
        job_id: str,
        job_type: str,
        params: Mapping[str, Any],
        *,
        job_ttl: int,
        max_queue: int,
        payload: bytes | None = None,
        idempotency_key: str | None = None,
        fingerprint: str = "",
    ) -> tuple[str, bool]:
        """Store and enqueue a job atomically; returns ``(job_id, created)``.

        Raises QueueFull when ``max_queue`` jobs wait, IdempotencyConflict when the key was used
        for a different request.
        """
        k = self.keys
        reply = await self._submit(
            keys=[k.job(job_id), k.input(job_id), k.queued, k.stream,
                  k.idem(idempotency_key or ""), k.metrics],
            args=[job_id, job_type, json.dumps(dict(params)), repr(time.time()), job_ttl, max_queue,
                  payload or b"", "1" if idempotency_key else "0", fingerprint],
        )
        kind = _s(reply[0])
        if kind == "full":
            raise QueueFull(f"the queue is full ({max_queue} jobs waiting); retry later")
        if kind == "existing":
            prior_id, _, prior_fp = (_s(reply[1]) or "").partition("|")
            if prior_fp != fingerprint:
                raise IdempotencyConflict("this Idempotency-Key was already used for a different request")
            return prior_id, False
        return _s(reply[1]) or job_id, True

    async def get(self, job_id: str) -> JobRecord | None:
        return JobRecord.from_hash(await self.r.hgetall(self.keys.job(job_id)))

    async def queue_position(self, job_id: str) -> int | None:
        rank = await self.r.zrank(self.keys.queued, job_id)
        return int(rank) if rank is not None else None

    async def cancel(self, job_id: str) -> str:
        """``'canceled'`` (was queued), ``'canceling'`` (running: stops at its next step),
        ``'missing'``, or ``'finished:<status>'`` (nothing to cancel)."""
        k = self.keys
        reply = await self._cancel(
            keys=[k.job(job_id), k.queued, k.metrics, k.input(job_id)],
            args=[repr(time.time()), _error_json("canceled", "canceled before it ran")],
        )
        return _s(reply) or "missing"

    async def result_file(self, job_id: str, k: int, field_name: str) -> tuple[bool, bytes | None]:
        """``(result_exists, bytes_of_field)``: tells an expired result from a missing format."""
        key = self.keys.result(job_id, k)
        async with self.r.pipeline(transaction=False) as pipe:
            pipe.exists(key)
            pipe.hget(key, field_name)
            exists, data = await pipe.execute()
        return bool(exists), data

    async def has_latent(self, job_id: str, k: int) -> bool:
        """Whether result ``k`` still holds its latent (a shape handle is usable)."""
        return bool(await self.r.hexists(self.keys.result(job_id, k), "latent"))

    async def live_workers(self) -> list[dict[str, Any]]:
        """Workers whose heartbeat key has not expired (dead ones are pruned from the set)."""
        ids = [_s(i) or "" for i in await self.r.smembers(self.keys.workers)]
        if not ids:
            return []
        async with self.r.pipeline(transaction=False) as pipe:
            for wid in ids:
                pipe.hgetall(self.keys.worker(wid))
            hashes = await pipe.execute()
        live, dead = [], []
        for wid, h in zip(ids, hashes, strict=True):
            if h:
                info = {_s(a): _s(b) for a, b in h.items()}
                info["info"] = _json(info.get("info"), {})
                live.append(info)
            else:
                dead.append(wid)
        if dead:
            await self.r.srem(self.keys.workers, *dead)
        return live

    async def metrics(self) -> MetricsSnapshot:
        k = self.keys
        async with self.r.pipeline(transaction=False) as pipe:
            pipe.hgetall(k.metrics)
            pipe.hgetall(k.hist)
            pipe.zcard(k.queued)
            counters, hist, depth = await pipe.execute()
        try:
            pending = await self.r.xpending(k.stream, GROUP)
            in_flight = int(pending.get("pending", 0))
        except redis.ResponseError:  # no group yet: no worker ever started
            in_flight = 0
        return MetricsSnapshot(
            counters={_s(a) or "": float(b) for a, b in counters.items()},
            hist={_s(a) or "": float(b) for a, b in hist.items()},
            queue_depth=int(depth),
            in_flight=in_flight,
            workers=await self.live_workers(),
        )


# --------------------------------------------------------------------------------------------------
# Worker side
# --------------------------------------------------------------------------------------------------


@dataclass
class Delivery:
    """A stream entry this worker holds (read or reclaimed), until it is acknowledged."""

    msg_id: str
    job_id: str
    reclaimed: bool = False


@dataclass
class StoredShape:
    """One output shape as the worker stores it: files by format (priority order), latent, meta."""

    files: dict[str, bytes]
    latent: bytes | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def fit_results(shapes: list[StoredShape], cap_bytes: int, primary: str) -> list[StoredShape]:
    """Keep, per shape, the primary format and GLB, then other formats while the job fits the cap.

    Raises ResultTooLarge if even the primary formats do not fit: a clear failure beats an OOM.
    """
    must = {primary, "glb"}
    kept = [StoredShape({f: b for f, b in s.files.items() if f in must}, s.latent, s.meta) for s in shapes]
    total = sum(len(b) for s in kept for b in s.files.values()) + sum(len(s.latent or b"") for s in kept)
    if total > cap_bytes:
        raise ResultTooLarge(f"result is {total} bytes, over the result store's cap of {cap_bytes} bytes")
    for src, dst in zip(shapes, kept, strict=True):
        for fmt, data in src.files.items():
            if fmt not in dst.files and total + len(data) <= cap_bytes:
                dst.files[fmt] = data
                total += len(data)
    return kept


class JobQueue:
    """What a worker does with Redis. Blocking client: the worker is a plain loop, not an event loop."""

    def __init__(self, client: redis.Redis, keys: Keys | None = None) -> None:
        self.r = client
        self.keys = keys or Keys()
        self._progress = client.register_script(_PROGRESS)

    # -- consuming -----------------------------------------------------------------------------------
    def ensure_group(self) -> None:
        """Create the consumer group from the stream's start, so jobs submitted earlier are delivered."""
        try:
            self.r.xgroup_create(self.keys.stream, GROUP, id="0", mkstream=True)
        except redis.ResponseError as exc:
            if "BUSYGROUP" not in str(exc):
                raise

    def read(self, consumer: str, count: int, block_ms: int) -> list[Delivery]:
        """New entries for this consumer (blocks up to ``block_ms``; 0 means do not block)."""
        try:
            reply = self.r.xreadgroup(GROUP, consumer, {self.keys.stream: ">"}, count=max(1, count),
                                      block=block_ms if block_ms > 0 else None)
        except redis.ResponseError as exc:
            if "NOGROUP" not in str(exc):
                raise
            self.ensure_group()  # Redis was restarted (or flushed) under us
            return []
        return [Delivery(_s(mid) or "", _s(fields.get(b"job")) or "")
                for _, entries in reply or [] for mid, fields in entries]

    def reclaim(self, consumer: str, min_idle_ms: int, count: int = 16) -> list[Delivery]:
        """Take over entries idle for ``min_idle_ms``: their worker stopped heartbeating."""
        try:
            reply = self.r.xautoclaim(self.keys.stream, GROUP, consumer, min_idle_ms, "0-0", count=count)
        except redis.ResponseError as exc:
            if "NOGROUP" not in str(exc):
                raise
            self.ensure_group()
            return []
        return [Delivery(_s(mid) or "", _s(fields.get(b"job")) or "", reclaimed=True)
                for mid, fields in reply[1] if fields]

    def get(self, job_id: str) -> JobRecord | None:
        return JobRecord.from_hash(self.r.hgetall(self.keys.job(job_id)))

    def payload(self, job_id: str) -> bytes | None:
        return self.r.get(self.keys.input(job_id))

    def handle_latent(self, handle: str) -> bytes | None:
        """The shape code (.npz, ``models.codes``) behind a handle ``"{job_id}.{k}"``; None once it expired."""
        job_id, k = parse_handle(handle)
        return self.r.hget(self.keys.result(job_id, k), "latent")

    def ack(self, msg_id: str) -> None:
        pipe = self.r.pipeline()
        pipe.xack(self.keys.stream, GROUP, msg_id)
        pipe.xdel(self.keys.stream, msg_id)
        pipe.execute()

    def _ack_in(self, pipe: redis.client.Pipeline, msg_id: str) -> None:
        pipe.xack(self.keys.stream, GROUP, msg_id)
        pipe.xdel(self.keys.stream, msg_id)

    # -- state transitions (each one a WATCH/MULTI/EXEC on the job hash) ----------------------------
    def start(self, d: Delivery, worker_id: str, max_deliveries: int) -> str | int:
        """Mark running; returns the attempt number, ``'skip'`` (finished, canceled or expired: the
        entry is acknowledged) or ``'dead'`` (too many deliveries: failed as ``worker_lost``)."""
        jk = self.keys.job(d.job_id)

        def txn(pipe: redis.client.Pipeline) -> str | int:
            status, attempts_raw, job_type = pipe.hmget(jk, "status", "attempts", "type")
            st, attempts, jtype = _s(status), int(_s(attempts_raw) or 0), _s(job_type) or "unknown"
            pipe.multi()
            if st not in (JobStatus.queued.value, JobStatus.running.value):
                self._ack_in(pipe, d.msg_id)
                return "skip"
            if attempts >= max_deliveries:
                msg = (f"gave up after {attempts} attempts: the worker running this job stopped responding "
                       "each time (crash, kill or out of memory)")
                self._end_in(pipe, d, jtype, JobStatus.failed, {"error": _error_json("worker_lost", msg)})
                pipe.xadd(self.keys.dead, {"job": d.job_id, "reason": msg}, maxlen=DEAD_LETTER_MAXLEN,
                          approximate=True)
                return "dead"
            pipe.hset(jk, mapping={"status": JobStatus.running.value, "worker": worker_id,
                                   "started_at": repr(time.time()), "progress": ""})
            pipe.hincrby(jk, "attempts", 1)
            pipe.hincrby(jk, "version", 1)
            pipe.zrem(self.keys.queued, d.job_id)
            return attempts + 1

        return self.r.transaction(txn, jk, value_from_callable=True)

    def _end_in(self, pipe: redis.client.Pipeline, d: Delivery, job_type: str, status: JobStatus,
                fields: Mapping[str, str]) -> None:
        jk = self.keys.job(d.job_id)
        pipe.hset(jk, mapping={"status": status.value, "finished_at": repr(time.time()), **fields})
        pipe.hincrby(jk, "version", 1)
        pipe.zrem(self.keys.queued, d.job_id)
        pipe.delete(self.keys.input(d.job_id))
        pipe.hincrby(self.keys.metrics, _counter_field(job_type, status.value), 1)
        self._ack_in(pipe, d.msg_id)

    def _owned_txn(self, d: Delivery, worker_id: str, write: Any) -> bool:
        """Run ``write(pipe, job_type)`` in a transaction only if this worker still owns the running
        job; the entry is acknowledged either way. Returns whether it wrote."""
        jk = self.keys.job(d.job_id)

        def txn(pipe: redis.client.Pipeline) -> bool:
            status, owner, job_type = pipe.hmget(jk, "status", "worker", "type")
            pipe.multi()
            if _s(status) != JobStatus.running.value or _s(owner) != worker_id:
                self._ack_in(pipe, d.msg_id)
                return False
            write(pipe, _s(job_type) or "unknown")
            return True

        return self.r.transaction(txn, jk, value_from_callable=True)

    def finish(self, d: Delivery, worker_id: str, shapes: list[StoredShape], *, timings: Mapping[str, float],
               batch_size: int, result_ttl: int, job_ttl: int) -> bool:
        """Store the results and mark succeeded, then acknowledge: all in one transaction."""
        expire_at = time.time() + result_ttl
        metas = [{**s.meta, "index": k, "formats": list(s.files), "latent": s.latent is not None}
                 for k, s in enumerate(shapes)]

        def write(pipe: redis.client.Pipeline, job_type: str) -> None:
            for k, s in enumerate(shapes):
                rk = self.keys.result(d.job_id, k)
                pipe.delete(rk)
                pipe.hset(rk, mapping={**s.files, **({"latent": s.latent} if s.latent is not None else {})})
                pipe.expire(rk, result_ttl)
            self._end_in(pipe, d, job_type, JobStatus.succeeded, {
                "results": json.dumps(metas), "timings": json.dumps(dict(timings)),
                "batch_size": str(batch_size), "results_expire_at": repr(expire_at)})
            pipe.expire(self.keys.job(d.job_id), max(job_ttl, result_ttl))

        return self._owned_txn(d, worker_id, write)

    def fail(self, d: Delivery, worker_id: str, error_type: str, message: str,
             timings: Mapping[str, float] | None = None) -> bool:
        def write(pipe: redis.client.Pipeline, job_type: str) -> None:
            self._end_in(pipe, d, job_type, JobStatus.failed, {
                "error": _error_json(error_type, message), "timings": json.dumps(dict(timings or {}))})

        return self._owned_txn(d, worker_id, write)

    def cancel_running(self, d: Delivery, worker_id: str) -> bool:
        """The worker saw ``cancel_requested``: the job stops here, with no result."""
        def write(pipe: redis.client.Pipeline, job_type: str) -> None:
            self._end_in(pipe, d, job_type, JobStatus.canceled,
                         {"error": _error_json("canceled", "canceled while running")})

        return self._owned_txn(d, worker_id, write)

    def hand_back(self, d: Delivery, worker_id: str) -> None:
        """Return a job this worker holds to the queue (shutdown): re-added to the stream, the old entry
        acknowledged, the attempt not counted."""
        jk = self.keys.job(d.job_id)

        def txn(pipe: redis.client.Pipeline) -> None:
            status, owner, created = pipe.hmget(jk, "status", "worker", "created_at")
            st = _s(status)
            pipe.multi()
            if st == JobStatus.queued.value or (st == JobStatus.running.value and _s(owner) == worker_id):
                if st == JobStatus.running.value:
                    pipe.hincrby(jk, "attempts", -1)
                pipe.hset(jk, mapping={"status": JobStatus.queued.value, "worker": "", "progress": ""})
                pipe.hincrby(jk, "version", 1)
                pipe.zadd(self.keys.queued, {d.job_id: float(_s(created) or time.time())})
                pipe.xadd(self.keys.stream, {"job": d.job_id})
            self._ack_in(pipe, d.msg_id)

        self.r.transaction(txn, jk)

    def report_progress(self, job_ids: Iterable[str], progress: Mapping[str, Any]) -> dict[str, str]:
        """Write progress to each job; returns job id -> ``'1'`` (cancel requested), ``'0'`` or ``'gone'``."""
        ids = list(job_ids)
        text = json.dumps(dict(progress))
        pipe = self.r.pipeline(transaction=False)
        for job_id in ids:
            self._progress(keys=[self.keys.job(job_id)], args=[text], client=pipe)
        return {job_id: _s(flag) or "0" for job_id, flag in zip(ids, pipe.execute(), strict=True)}

    # -- liveness ------------------------------------------------------------------------------------
    def heartbeat(self, consumer: str, info: Mapping[str, str], held: Iterable[str], ttl_ms: int) -> None:
        """Refresh this worker's key and reset the idle time of every entry it holds."""
        wk = self.keys.worker(consumer)
        pipe = self.r.pipeline(transaction=False)
        pipe.hset(wk, mapping={**info, "last_seen": repr(time.time())})
        pipe.pexpire(wk, ttl_ms)
        pipe.sadd(self.keys.workers, consumer)
        pipe.execute()
        ids = list(held)
        if ids:
            # ResponseError: the group went with a Redis restart; the read loop recreates it
            with contextlib.suppress(redis.ResponseError):
                self.r.xclaim(self.keys.stream, GROUP, consumer, 0, ids, justid=True)

    def deregister(self, consumer: str) -> None:
        pipe = self.r.pipeline(transaction=False)
        pipe.delete(self.keys.worker(consumer))
        pipe.srem(self.keys.workers, consumer)
        pipe.execute()
        self.forget_consumer(consumer)

    def forget_consumer(self, consumer: str) -> None:
        """Remove a consumer from the group once it holds no entries (keeps XINFO readable)."""
        try:
            for c in self.r.xinfo_consumers(self.keys.stream, GROUP):
                if _s(c["name"]) == consumer and int(c["pending"]) == 0:
                    self.r.xgroup_delconsumer(self.keys.stream, GROUP, consumer)
        except redis.ResponseError:
            pass

    def prune_consumers(self, idle_ms: int) -> None:
        """Drop consumers of dead workers that hold nothing (a crashed worker never deregisters)."""
        try:
            consumers = self.r.xinfo_consumers(self.keys.stream, GROUP)
        except redis.ResponseError:
            return
        for c in consumers:
            name = _s(c["name"]) or ""
            idle_and_empty = int(c["pending"]) == 0 and int(c["idle"]) > idle_ms
            if idle_and_empty and not self.r.exists(self.keys.worker(name)):
                self.r.xgroup_delconsumer(self.keys.stream, GROUP, name)

    # -- metrics -------------------------------------------------------------------------------------
    def observe(self, name: str, label: str, value: float) -> None:
        """Add one observation to a Redis-held histogram (see :data:`HISTOGRAMS`)."""
        _, bounds = HISTOGRAMS[name]
        bucket = bisect.bisect_left(bounds, value)  # index len(bounds) is +Inf
        pipe = self.r.pipeline(transaction=False)
        pipe.hincrby(self.keys.hist, f"{name}|{label}|{bucket}", 1)
        pipe.hincrbyfloat(self.keys.hist, f"{name}|{label}|sum", value)
        pipe.hincrby(self.keys.hist, f"{name}|{label}|count", 1)
        pipe.execute()
