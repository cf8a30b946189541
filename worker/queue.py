"""The workers' side of the Redis protocol (:mod:`wavediff.worker.protocol`): read and reclaim stream
entries, run each job's state transitions, store results, heartbeat. A blocking client: the worker is a
plain loop, not an event loop. A queue is bound to one model: it reads, reclaims and re-queues on that
model's stream only.

A job's stream entry is acknowledged only after its result (or failure) is stored, in the same
MULTI/EXEC as the state change. A worker heartbeats the entries it holds (XCLAIM JUSTID resets their
idle time); entries of a dead worker go idle and another worker takes them with XAUTOCLAIM. Each
start counts an attempt; past ``max_deliveries`` the job fails as ``worker_lost`` instead of looping.
"""

from __future__ import annotations

import bisect
import contextlib
import json
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar, cast

import redis
from redis.typing import EncodableT, FieldT, StreamIdT

from wavediff.client.contract import JobStatus, parse_handle
from wavediff.client.errors import ResultTooLarge
from wavediff.worker.protocol import (
    DEAD_LETTER_MAXLEN,
    DEFAULT_MODEL,
    GROUP,
    HISTOGRAMS,
    PROGRESS_SCRIPT,
    JobRecord,
    Keys,
    counter_field,
    decoded,
    encoded,
    error_json,
)

T = TypeVar("T")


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


def hash_fields(*parts: Mapping[str, str | bytes]) -> dict[FieldT, EncodableT]:
    """``{**part, ...}`` as an HSET mapping: redis-py's ``mapping`` has an invariant key type, so it takes
    no ``dict[str, str]`` as it is."""
    merged: dict[FieldT, EncodableT] = {}
    for part in parts:
        merged.update(part.items())
    return merged


class JobQueue:
    """What a worker of ``model`` does with Redis. Blocking client: the worker is a plain loop."""

    def __init__(self, client: redis.Redis, keys: Keys | None = None, model: str = DEFAULT_MODEL) -> None:
        self.redis = client
        self.keys = keys or Keys()
        self.model = model
        self.stream = self.keys.stream(model)
        self._progress = client.register_script(PROGRESS_SCRIPT)

    # -- consuming -----------------------------------------------------------------------------------
    def ensure_group(self) -> None:
        """Create the consumer group from the stream's start, so jobs submitted earlier are delivered."""
        try:
            self.redis.xgroup_create(self.stream, GROUP, id="0", mkstream=True)
        except redis.ResponseError as exc:
            if "BUSYGROUP" not in str(exc):
                raise

    def read(self, consumer: str, count: int, block_ms: int) -> list[Delivery]:
        """New entries for this consumer (blocks up to ``block_ms``; 0 means do not block)."""
        try:
            reply = self.redis.xreadgroup(GROUP, consumer, {self.stream: ">"}, count=max(1, count),
                                      block=block_ms if block_ms > 0 else None)
        except redis.ResponseError as exc:
            if "NOGROUP" not in str(exc):
                raise
            self.ensure_group()  # Redis was restarted (or flushed) under us
            return []
        streams = reply or []
        if not isinstance(streams, list):  # RESP2 (this client's protocol) replies [[stream, entries], ...]
            raise TypeError(f"XREADGROUP replied a {type(streams).__name__}: the worker speaks RESP2")
        return [Delivery(decoded(mid) or "", decoded(fields.get(b"job")) or "")
                for _, entries in streams for mid, fields in entries]

    def reclaim(self, consumer: str, min_idle_ms: int, count: int = 16) -> list[Delivery]:
        """Take over entries idle for ``min_idle_ms``: their worker stopped heartbeating."""
        try:
            reply = self.redis.xautoclaim(self.stream, GROUP, consumer, min_idle_ms, "0-0", count=count)
        except redis.ResponseError as exc:
            if "NOGROUP" not in str(exc):
                raise
            self.ensure_group()
            return []
        return [Delivery(decoded(mid) or "", decoded(fields.get(b"job")) or "", reclaimed=True)
                for mid, fields in reply[1] if fields]

    def get(self, job_id: str) -> JobRecord | None:
        return JobRecord.from_hash(self.redis.hgetall(self.keys.job(job_id)))

    def payload(self, job_id: str) -> bytes | None:
        return encoded(self.redis.get(self.keys.input(job_id)))

    def handle_latent(self, handle: str) -> bytes | None:
        """The shape code (.npz, ``models.codes``) behind a handle ``"{job_id}.{k}"``; None once it expired."""
        job_id, k = parse_handle(handle)
        return encoded(self.redis.hget(self.keys.result(job_id, k), "latent"))

    def handle_model(self, handle: str) -> str | None:
        """The model that made a handle's shape (None: its job is gone, or predates models)."""
        job_id, _ = parse_handle(handle)
        return decoded(self.redis.hget(self.keys.job(job_id), "model")) or None

    def ack(self, msg_id: str) -> None:
        pipe = self.redis.pipeline()
        pipe.xack(self.stream, GROUP, msg_id)
        pipe.xdel(self.stream, msg_id)
        pipe.execute()

    def _ack_in(self, pipe: redis.client.Pipeline, msg_id: str) -> None:
        pipe.xack(self.stream, GROUP, msg_id)
        pipe.xdel(self.stream, msg_id)

    def _transaction(self, txn: Callable[[redis.client.Pipeline], T], key: str) -> T:
        """``txn``'s value, run in a WATCH/MULTI/EXEC on ``key`` (retried while the key changes under it)."""
        # redis-py types transaction() for callables returning None, and its value as EXEC's reply; with
        # value_from_callable=True it returns what the callable returned.
        value = self.redis.transaction(txn, key, value_from_callable=True)  # type: ignore[arg-type]  # wants -> None
        return cast(T, value)

    # -- state transitions (each one a WATCH/MULTI/EXEC on the job hash) ----------------------------
    def start(self, d: Delivery, worker_id: str, max_deliveries: int) -> str | int:
        """Mark running; returns the attempt number, ``'skip'`` (finished, canceled or expired: the
        entry is acknowledged) or ``'dead'`` (too many deliveries: failed as ``worker_lost``)."""
        jk = self.keys.job(d.job_id)

        def txn(pipe: redis.client.Pipeline) -> str | int:
            status, attempts_raw, job_type = pipe.hmget(jk, "status", "attempts", "type")
            st, attempts, jtype = decoded(status), int(decoded(attempts_raw) or 0), decoded(job_type) or "unknown"
            pipe.multi()
            if st not in (JobStatus.queued.value, JobStatus.running.value):
                self._ack_in(pipe, d.msg_id)
                return "skip"
            if attempts >= max_deliveries:
                msg = (f"gave up after {attempts} attempts: the worker running this job stopped responding "
                       "each time (crash, kill or out of memory)")
                self._end_in(pipe, d, jtype, JobStatus.failed, {"error": error_json("worker_lost", msg)})
                pipe.xadd(self.keys.dead, {"job": d.job_id, "model": self.model, "reason": msg},
                          maxlen=DEAD_LETTER_MAXLEN, approximate=True)
                return "dead"
            pipe.hset(jk, mapping={"status": JobStatus.running.value, "worker": worker_id,
                                   "started_at": repr(time.time()), "progress": "", "stages": ""})
            pipe.hincrby(jk, "attempts", 1)
            pipe.hincrby(jk, "version", 1)
            self._unqueue_in(pipe, d.job_id)
            return attempts + 1

        return self._transaction(txn, jk)

    def _end_in(self, pipe: redis.client.Pipeline, d: Delivery, job_type: str, status: JobStatus,
                fields: Mapping[str, str]) -> None:
        jk = self.keys.job(d.job_id)
        pipe.hset(jk, mapping=hash_fields({"status": status.value, "finished_at": repr(time.time())}, fields))
        pipe.hincrby(jk, "version", 1)
        self._unqueue_in(pipe, d.job_id)
        pipe.delete(self.keys.input(d.job_id))
        pipe.hincrby(self.keys.metrics, counter_field(job_type, status.value, self.model), 1)
        self._ack_in(pipe, d.msg_id)

    def _unqueue_in(self, pipe: redis.client.Pipeline, job_id: str) -> None:
        pipe.zrem(self.keys.queued, job_id)
        pipe.zrem(self.keys.queued_in(self.model), job_id)

    def _owned_txn(self, d: Delivery, worker_id: str, write: Any) -> bool:
        """Run ``write(pipe, job_type)`` in a transaction only if this worker still owns the running
        job; the entry is acknowledged either way. Returns whether it wrote."""
        jk = self.keys.job(d.job_id)

        def txn(pipe: redis.client.Pipeline) -> bool:
            status, owner, job_type = pipe.hmget(jk, "status", "worker", "type")
            pipe.multi()
            if decoded(status) != JobStatus.running.value or decoded(owner) != worker_id:
                self._ack_in(pipe, d.msg_id)
                return False
            write(pipe, decoded(job_type) or "unknown")
            return True

        return self._transaction(txn, jk)

    def finish(self, d: Delivery, worker_id: str, shapes: list[StoredShape], *, timings: Mapping[str, float],
               batch_size: int, result_ttl: int, job_ttl: int) -> bool:
        """Store the results and mark succeeded, then acknowledge: all in one transaction."""
        expire_at = time.time() + result_ttl
        metas = [{**s.meta, "index": k, "formats": list(s.files), "latent": s.latent is not None,
                  "model": self.model} for k, s in enumerate(shapes)]

        def write(pipe: redis.client.Pipeline, job_type: str) -> None:
            for k, s in enumerate(shapes):
                rk = self.keys.result(d.job_id, k)
                pipe.delete(rk)
                pipe.hset(rk, mapping=hash_fields(s.files, {"latent": s.latent} if s.latent is not None else {}))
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
                "error": error_json(error_type, message), "timings": json.dumps(dict(timings or {}))})

        return self._owned_txn(d, worker_id, write)

    def cancel_running(self, d: Delivery, worker_id: str) -> bool:
        """The worker saw ``cancel_requested``: the job stops here, with no result."""
        def write(pipe: redis.client.Pipeline, job_type: str) -> None:
            self._end_in(pipe, d, job_type, JobStatus.canceled,
                         {"error": error_json("canceled", "canceled while running")})

        return self._owned_txn(d, worker_id, write)

    def hand_back(self, d: Delivery, worker_id: str) -> None:
        """Return a job this worker holds to the queue (shutdown): re-added to the stream, the old entry
        acknowledged, the attempt not counted."""
        jk = self.keys.job(d.job_id)

        def txn(pipe: redis.client.Pipeline) -> None:
            status, owner, created = pipe.hmget(jk, "status", "worker", "created_at")
            st = decoded(status)
            pipe.multi()
            if st == JobStatus.queued.value or (st == JobStatus.running.value and decoded(owner) == worker_id):
                if st == JobStatus.running.value:
                    pipe.hincrby(jk, "attempts", -1)
                pipe.hset(jk, mapping={"status": JobStatus.queued.value, "worker": "", "progress": "", "stages": ""})
                pipe.hincrby(jk, "version", 1)
                score = {d.job_id: float(decoded(created) or time.time())}
                pipe.zadd(self.keys.queued, score)
                pipe.zadd(self.keys.queued_in(self.model), score)
                pipe.xadd(self.stream, {"job": d.job_id})
            self._ack_in(pipe, d.msg_id)

        self.redis.transaction(txn, jk)

    def report_progress(self, job_ids: Iterable[str], progress: Mapping[str, Any]) -> dict[str, str]:
        """Write progress to each job; returns job id -> ``'1'`` (cancel requested), ``'0'`` or ``'gone'``."""
        ids = list(job_ids)
        text = json.dumps(dict(progress))
        pipe = self.redis.pipeline(transaction=False)
        for job_id in ids:
            self._progress(keys=[self.keys.job(job_id)], args=[text], client=pipe)
        return {job_id: decoded(flag) or "0" for job_id, flag in zip(ids, pipe.execute(), strict=True)}

    # -- liveness ------------------------------------------------------------------------------------
    def heartbeat(self, consumer: str, info: Mapping[str, str], held: Iterable[str], ttl_ms: int,
                  card: str | None = None) -> None:
        """Refresh this worker's key and reset the idle time of every entry it holds; with the model's
        ``card`` (JSON, once loaded) also announce the model in ``{ns}:models``, where it stays listed."""
        wk = self.keys.worker(consumer)
        pipe = self.redis.pipeline(transaction=False)
        pipe.hset(wk, mapping=hash_fields(info, {"model": self.model, "last_seen": repr(time.time())}))
        pipe.pexpire(wk, ttl_ms)
        pipe.sadd(self.keys.workers, consumer)
        if card:
            pipe.hset(self.keys.models, self.model, card)
        pipe.execute()
        ids: list[StreamIdT] = list(held)
        if ids:
            # ResponseError: the group went with a Redis restart; the read loop recreates it
            with contextlib.suppress(redis.ResponseError):
                self.redis.xclaim(self.stream, GROUP, consumer, 0, ids, justid=True)

    def deregister(self, consumer: str) -> None:
        pipe = self.redis.pipeline(transaction=False)
        pipe.delete(self.keys.worker(consumer))
        pipe.srem(self.keys.workers, consumer)
        pipe.execute()
        self.forget_consumer(consumer)

    def forget_consumer(self, consumer: str) -> None:
        """Remove a consumer from the group once it holds no entries (keeps XINFO readable)."""
        try:
            for c in self.redis.xinfo_consumers(self.stream, GROUP):
                if decoded(c["name"]) == consumer and int(c["pending"]) == 0:
                    self.redis.xgroup_delconsumer(self.stream, GROUP, consumer)
        except redis.ResponseError:
            pass

    def prune_consumers(self, idle_ms: int) -> None:
        """Drop consumers of dead workers that hold nothing (a crashed worker never deregisters)."""
        try:
            consumers = self.redis.xinfo_consumers(self.stream, GROUP)
        except redis.ResponseError:
            return
        for c in consumers:
            name = decoded(c["name"]) or ""
            idle_and_empty = int(c["pending"]) == 0 and int(c["idle"]) > idle_ms
            if idle_and_empty and not self.redis.exists(self.keys.worker(name)):
                self.redis.xgroup_delconsumer(self.stream, GROUP, name)

    # -- metrics -------------------------------------------------------------------------------------
    def observe(self, name: str, label: str, value: float) -> None:
        """Add one observation to a Redis-held histogram (see :data:`HISTOGRAMS`)."""
        _, bounds = HISTOGRAMS[name]
        bucket = bisect.bisect_left(bounds, value)  # index len(bounds) is +Inf
        pipe = self.redis.pipeline(transaction=False)
        pipe.hincrby(self.keys.hist, f"{name}|{label}|{bucket}", 1)
        pipe.hincrbyfloat(self.keys.hist, f"{name}|{label}|sum", value)
        pipe.hincrby(self.keys.hist, f"{name}|{label}|count", 1)
        pipe.execute()
