"""The API's side of the Redis protocol (:mod:`wavediff.worker.protocol`): submit, read, cancel, fetch
results, observe the fleet. redis.asyncio, so the event loop never blocks on Redis."""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import redis
import redis.asyncio as aioredis
from pydantic import ValidationError

from wavediff.client.contract import ModelCard
from wavediff.client.errors import IdempotencyConflict, QueueFull
from wavediff.worker.protocol import (
    CANCEL_SCRIPT,
    GROUP,
    SUBMIT_SCRIPT,
    VIEW_SCRIPT,
    JobRecord,
    Keys,
    decoded,
    error_json,
)


@dataclass
class MetricsSnapshot:
    counters: dict[str, float]
    hist: dict[str, float]
    queue_depth: dict[str, int]  # per model
    in_flight: dict[str, int]  # per model
    workers: list[dict[str, Any]]


class JobView(NamedTuple):
    """A job with what its status shows while it is queued (both ``None``/0 once it is not)."""

    record: JobRecord
    queue_position: int | None = None  # jobs of the same model ahead of it
    ready_workers: int = 0  # live workers with its model loaded


@functools.lru_cache(maxsize=256)
def _card(raw: str | None) -> ModelCard | None:
    """A worker's published card; ``None`` while it loads (or for a card this API cannot read). Cached by
    its JSON: every submission resolves its model against the cards, which change only with a new worker.
    Callers must not mutate the card they get."""
    try:
        return ModelCard.model_validate_json(raw) if raw else None
    except ValidationError:
        return None


# The rate limit's token bucket (server.ratelimit). KEYS[1] the client's bucket; ARGV rate (tokens/s),
# burst. Redis's own clock, so API hosts whose clocks disagree still share one bucket.
TOKEN_BUCKET = """
local now_t = redis.call('TIME')
local now = tonumber(now_t[1]) * 1000 + math.floor(tonumber(now_t[2]) / 1000)
local rate, burst = tonumber(ARGV[1]), tonumber(ARGV[2])
local state = redis.call('HMGET', KEYS[1], 'tokens', 'ts')
local tokens = tonumber(state[1]) or burst
local ts = tonumber(state[2]) or now
tokens = math.min(burst, tokens + math.max(0, now - ts) * rate / 1000)
local wait_ms = 0
if tokens >= 1 then tokens = tokens - 1 else wait_ms = math.ceil((1 - tokens) * 1000 / rate) end
redis.call('HSET', KEYS[1], 'tokens', tostring(tokens), 'ts', now)
redis.call('PEXPIRE', KEYS[1], math.ceil(burst * 1000 / rate) + 1000)
return wait_ms
"""


class AsyncJobStore:
    """What the API does with Redis: submit, read, cancel, fetch results, observe the fleet."""

    def __init__(self, client: aioredis.Redis, keys: Keys | None = None) -> None:
        self.redis = client
        self.keys = keys or Keys()
        self._submit = client.register_script(SUBMIT_SCRIPT)
        self._cancel = client.register_script(CANCEL_SCRIPT)
        self._token = client.register_script(TOKEN_BUCKET)
        self._view = client.register_script(VIEW_SCRIPT)

    async def spend_token(self, client: str, rate: float, burst: int) -> int:
        """Take one token of ``client``'s bucket: 0, or the milliseconds until one is there."""
        return int(await self._token(keys=[self.keys.rate(client)], args=[rate, burst]))

    async def ping(self) -> bool:
        return bool(await self.redis.ping())

    async def submit(
        self,
        job_id: str,
        job_type: str,
        params: Mapping[str, Any],
        *,
        model: str,
        job_ttl: int,
        max_queue: int,
        payload: bytes | None = None,
        idempotency_key: str | None = None,
        fingerprint: str = "",
    ) -> tuple[str, bool]:
        """Store a job and put it on its model's stream atomically; returns ``(job_id, created)``.

        Raises QueueFull when ``max_queue`` jobs wait, IdempotencyConflict when the key was used
        for a different request.
        """
        k = self.keys
        reply = await self._submit(
            keys=[k.job(job_id), k.input(job_id), k.queued, k.stream(model),
                  k.idem(idempotency_key or ""), k.metrics, k.queued_in(model)],
            args=[job_id, job_type, json.dumps(dict(params)), repr(time.time()), job_ttl, max_queue,
                  payload or b"", "1" if idempotency_key else "0", fingerprint, model],
        )
        kind = decoded(reply[0])
        if kind == "full":
            raise QueueFull(f"the queue is full ({max_queue} jobs waiting); retry later")
        if kind == "existing":
            prior_id, _, prior_fp = (decoded(reply[1]) or "").partition("|")
            if prior_fp != fingerprint:
                raise IdempotencyConflict("this Idempotency-Key was already used for a different request")
            return prior_id, False
        return decoded(reply[1]) or job_id, True

    async def get(self, job_id: str) -> JobRecord | None:
        return JobRecord.from_hash(await self.redis.hgetall(self.keys.job(job_id)))

    async def view(self, job_id: str) -> JobView | None:
        """The job and, while it is queued, its position (jobs of the same model ahead: other models' jobs
        never hold it up) and its model's ready workers: one round trip, as a status poll is the most
        frequent request."""
        k = self.keys
        reply = await self._view(keys=[k.job(job_id), k.workers], args=[job_id, k.queued_in(""), k.worker("")])
        flat = reply[0]
        record = JobRecord.from_hash(dict(zip(flat[::2], flat[1::2], strict=True)))
        if record is None:
            return None
        if len(reply) == 1:
            return JobView(record)
        return JobView(record, reply[1] if isinstance(reply[1], int) else None, int(reply[2]))

    async def cancel(self, job_id: str, model: str) -> str:
        """``'canceled'`` (was queued), ``'canceling'`` (running: stops at its next step),
        ``'missing'``, or ``'finished:<status>'`` (nothing to cancel). ``model`` is the job's."""
        k = self.keys
        reply = await self._cancel(
            keys=[k.job(job_id), k.queued, k.metrics, k.input(job_id), k.queued_in(model)],
            args=[repr(time.time()), error_json("canceled", "canceled before it ran")],
        )
        return decoded(reply) or "missing"

    async def result_file(self, job_id: str, k: int, field_name: str) -> tuple[bool, bytes | None]:
        """``(result_exists, bytes_of_field)``: tells an expired result from a missing format."""
        key = self.keys.result(job_id, k)
        async with self.redis.pipeline(transaction=False) as pipe:
            pipe.exists(key)
            pipe.hget(key, field_name)
            exists, data = await pipe.execute()
        return bool(exists), data

    async def has_latent(self, job_id: str, k: int) -> bool:
        """Whether result ``k`` still holds its latent (a shape handle is usable)."""
        return bool(await self.redis.hexists(self.keys.result(job_id, k), "latent"))

    async def live_workers(self) -> list[dict[str, Any]]:
        """Workers whose heartbeat key has not expired (dead ones are pruned from the set)."""
        ids = [decoded(i) or "" for i in await self.redis.smembers(self.keys.workers)]
        if not ids:
            return []
        async with self.redis.pipeline(transaction=False) as pipe:
            for wid in ids:
                pipe.hgetall(self.keys.worker(wid))
            hashes = await pipe.execute()
        live: list[dict[str, Any]] = []
        dead: list[str] = []
        for wid, h in zip(ids, hashes, strict=True):
            if h:
                info: dict[str, Any] = {decoded(a) or "": decoded(b) for a, b in h.items()}
                info["card"] = _card(info.get("card"))
                live.append(info)
            else:
                dead.append(wid)
        if dead:
            await self.redis.srem(self.keys.workers, *dead)
        return live

    async def model_cards(self) -> dict[str, ModelCard]:
        """Every model a worker has announced (``{ns}:models``), with its latest card."""
        cards = {}
        for name, raw in (await self.redis.hgetall(self.keys.models)).items():
            card = _card(decoded(raw))
            if card is not None:
                cards[decoded(name) or ""] = card
        return cards

    async def metrics(self, models: Iterable[str]) -> MetricsSnapshot:
        """Counters, histograms, and queue depth and in-flight jobs of each of ``models``."""
        k, names = self.keys, sorted(models)
        async with self.redis.pipeline(transaction=False) as pipe:
            pipe.hgetall(k.metrics)
            pipe.hgetall(k.hist)
            for name in names:
                pipe.zcard(k.queued_in(name))
            counters, hist, *depths = await pipe.execute()
        in_flight = {}
        for name in names:
            try:
                pending = await self.redis.xpending(k.stream(name), GROUP)
                in_flight[name] = int(pending.get("pending", 0))
            except redis.ResponseError:  # no group yet: no worker of this model ever started
                in_flight[name] = 0
        return MetricsSnapshot(
            counters={decoded(a) or "": float(b) for a, b in counters.items()},
            hist={decoded(a) or "": float(b) for a, b in hist.items()},
            queue_depth={name: int(d) for name, d in zip(names, depths, strict=True)},
            in_flight=in_flight,
            workers=await self.live_workers(),
        )
