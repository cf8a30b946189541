"""The Redis queue protocol against a real, private redis-server: submission, the bound, idempotency,
cancel, start/finish/ack, heartbeats, reclaim of a dead consumer's jobs, dead letters, hand-back, and
per-model streams (a worker's queue sees only its model's jobs)."""

from __future__ import annotations

import asyncio
import secrets
import time
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
import redis
import redis.asyncio as aioredis
from service_fixtures import wait_until

from wavediff.client.contract import JobStatus, ModelCard
from wavediff.client.errors import IdempotencyConflict, QueueFull, ResultTooLarge
from wavediff.server.catalog import Catalog
from wavediff.server.store import AsyncJobStore
from wavediff.worker.protocol import GROUP, Keys, model_name, split_counter
from wavediff.worker.queue import JobQueue, StoredShape, fit_results

pytest_plugins = ["service_fixtures"]


MODEL = "tiny"


class Harness:
    """The API side (async store) and the worker side (sync queue of model ``tiny``) on one fresh namespace."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.keys = Keys(f"t{secrets.token_hex(4)}")
        self.r = redis.Redis.from_url(url)
        self.q = self.queue(MODEL)

    def queue(self, model: str) -> JobQueue:
        q = JobQueue(self.r, self.keys, model)
        q.ensure_group()
        return q

    def api(self, fn: Callable[[AsyncJobStore], Awaitable[Any]]) -> Any:
        async def main() -> Any:
            client = aioredis.Redis.from_url(self.url)
            try:
                return await fn(AsyncJobStore(client, self.keys))
            finally:
                await client.aclose()

        return asyncio.run(main())

    def submit(self, params: dict[str, Any] | None = None, max_queue: int = 100, idem: str | None = None,
               fingerprint: str = "fp", model: str = MODEL) -> tuple[str, bool]:
        job_id = secrets.token_urlsafe(16)
        params = params or {"n": 1, "seed": 1}
        return self.api(lambda s: s.submit(job_id, "generate", params, model=model, job_ttl=60,
                                           max_queue=max_queue, idempotency_key=idem, fingerprint=fingerprint))

    def ready(self, model: str) -> int:
        """Live workers with ``model`` loaded."""
        return Catalog(cards={}, workers=self.api(lambda s: s.live_workers())).ready_workers()[model]

    def pending(self, model: str = MODEL) -> int:
        return int(self.r.xpending(self.keys.stream(model), GROUP)["pending"])


@pytest.fixture
def h(redis_server: Any) -> Harness:
    return Harness(redis_server.url)


def test_a_queued_jobs_view_counts_jobs_and_ready_workers_of_its_own_model_only(h: Harness) -> None:
    assert h.api(lambda s: s.view("no-such-job")) is None
    other_first, _ = h.submit(model="other")
    first, _ = h.submit()
    second, _ = h.submit()
    h.q.heartbeat("ready-1", {"state": "ready"}, [], ttl_ms=600_000)
    h.q.heartbeat("loading", {"state": "loading"}, [], ttl_ms=600_000)
    h.queue("other").heartbeat("ready-other", {"state": "ready"}, [], ttl_ms=600_000)
    h.q.heartbeat("expired", {"state": "ready"}, [], ttl_ms=1)  # its hash expires; it stays in the set
    wait_until(lambda: not h.r.exists(h.keys.worker("expired")), 10, "the worker hash to expire")
    view = h.api(lambda s: s.view(second))
    assert view.record.id == second and view.queue_position == 1 and view.ready_workers == 1
    assert h.api(lambda s: s.view(other_first)).queue_position == 0
    assert h.api(lambda s: s.view(first)).queue_position == 0


def test_submit_read_start_finish_ack(h: Harness) -> None:
    job_id, created = h.submit()
    assert created
    record = h.q.get(job_id)
    assert record is not None and record.status is JobStatus.queued and record.params["seed"] == 1
    assert record.model == MODEL
    view = h.api(lambda s: s.view(job_id))
    assert view.record == record and (view.queue_position, view.ready_workers) == (0, 0)
    (d,) = h.q.read("w1", 8, 100)
    assert d.job_id == job_id
    assert h.q.start(d, "w1", max_deliveries=3) == 1
    assert h.api(lambda s: s.view(job_id)).queue_position is None
    assert h.r.zcard(h.keys.queued) == h.r.zcard(h.keys.queued_in(MODEL)) == 0
    assert h.q.report_progress([job_id], {"stage": "sampling", "step": 1, "total": 4}) == {job_id: "0"}
    assert h.q.get(job_id).progress == {"stage": "sampling", "step": 1, "total": 4}  # type: ignore[union-attr]
    assert h.pending() == 1
    shape = StoredShape({"glb": b"glTF-bytes", "obj": b"v 0 0 0"}, b"npy", {"seed": 1})
    assert h.q.finish(d, "w1", [shape], timings={"sampling": 0.5}, batch_size=3, result_ttl=30, job_ttl=60)
    done = h.q.get(job_id)
    assert done is not None and done.status is JobStatus.succeeded and done.batch_size == 3
    assert done.results[0]["formats"] == ["glb", "obj"] and done.timings == {"sampling": 0.5}
    assert done.results[0]["model"] == MODEL  # written by the worker: which model made the shape
    assert h.pending() == 0 and h.r.xlen(h.keys.stream(MODEL)) == 0  # acknowledged and deleted
    assert h.api(lambda s: s.result_file(job_id, 0, "glb")) == (True, b"glTF-bytes")
    assert h.api(lambda s: s.result_file(job_id, 0, "ply")) == (True, None)
    assert 0 < h.r.ttl(h.keys.result(job_id, 0)) <= 30
    assert not h.r.exists(h.keys.input(job_id))
    counters = h.api(lambda s: s.metrics([MODEL])).counters
    assert counters["jobs_total|generate|submitted|tiny"] == 1 and counters["jobs_total|generate|succeeded|tiny"] == 1


def test_bounded_queue(h: Harness) -> None:
    h.submit(max_queue=2)
    h.submit(max_queue=2)
    with pytest.raises(QueueFull):
        h.submit(max_queue=2)
    assert h.api(lambda s: s.metrics([MODEL])).queue_depth == {MODEL: 2}
    with pytest.raises(QueueFull):  # the bound counts every model's queued jobs
        h.submit(max_queue=2, model="other")


def test_idempotency_key(h: Harness) -> None:
    first, created = h.submit(idem="k1", fingerprint="same")
    again, created_again = h.submit(idem="k1", fingerprint="same")
    assert created and not created_again and again == first
    with pytest.raises(IdempotencyConflict):
        h.submit(idem="k1", fingerprint="different")
    assert h.r.xlen(h.keys.stream(MODEL)) == 1


def test_cancel_queued_never_runs(h: Harness) -> None:
    job_id, _ = h.submit()
    assert h.api(lambda s: s.cancel(job_id, MODEL)) == "canceled"
    assert h.r.zcard(h.keys.queued) == h.r.zcard(h.keys.queued_in(MODEL)) == 0
    assert h.api(lambda s: s.cancel(job_id, MODEL)) == "finished:canceled"
    (d,) = h.q.read("w1", 8, 100)
    assert h.q.start(d, "w1", 3) == "skip"
    record = h.q.get(job_id)
    assert record is not None and record.status is JobStatus.canceled and record.started_at is None
    assert record.error == {"error": "canceled before it ran", "error_type": "canceled"}
    assert h.pending() == 0
    assert h.api(lambda s: s.cancel("nope", MODEL)) == "missing"
    assert h.api(lambda s: s.metrics([MODEL])).counters["jobs_total|generate|canceled|tiny"] == 1


def test_cancel_running_is_seen_by_progress(h: Harness) -> None:
    job_id, _ = h.submit()
    (d,) = h.q.read("w1", 8, 100)
    h.q.start(d, "w1", 3)
    assert h.api(lambda s: s.cancel(job_id, MODEL)) == "canceling"
    assert h.q.report_progress([job_id], {"stage": "sampling", "step": 2, "total": 4}) == {job_id: "1"}
    assert h.q.cancel_running(d, "w1")
    assert h.q.get(job_id).status is JobStatus.canceled  # type: ignore[union-attr]
    assert h.pending() == 0


def test_progress_never_recreates_a_vanished_job(h: Harness) -> None:
    assert h.q.report_progress(["gone-job"], {"stage": "s", "step": 1, "total": 2}) == {"gone-job": "gone"}
    assert not h.r.exists(h.keys.job("gone-job"))


def test_only_the_owner_writes_the_result(h: Harness) -> None:
    job_id, _ = h.submit()
    (d,) = h.q.read("w1", 8, 100)
    h.q.start(d, "w1", 3)
    assert not h.q.finish(d, "someone-else", [StoredShape({"glb": b"x"})], timings={}, batch_size=1,
                          result_ttl=30, job_ttl=60)
    assert h.q.get(job_id).status is JobStatus.running  # type: ignore[union-attr]


def test_dead_consumer_is_reclaimed_then_dead_lettered(h: Harness) -> None:
    job_id, _ = h.submit()
    (d,) = h.q.read("dead-1", 8, 100)
    assert h.q.start(d, "dead-1", max_deliveries=2) == 1  # ... and the worker dies
    assert h.q.reclaim("w2", min_idle_ms=600_000) == []  # not idle long enough
    (d2,) = wait_until(lambda: h.q.reclaim("w2", min_idle_ms=200), 10, "the entry to idle 200 ms")
    assert d2.job_id == job_id and d2.reclaimed
    assert h.q.start(d2, "w2", max_deliveries=2) == 2  # ... and this worker dies too
    (d3,) = wait_until(lambda: h.q.reclaim("w3", min_idle_ms=200), 10, "the entry to idle 200 ms again")
    assert h.q.start(d3, "w3", max_deliveries=2) == "dead"
    record = h.q.get(job_id)
    assert record is not None and record.status is JobStatus.failed
    assert record.error is not None and record.error["error_type"] == "worker_lost"
    assert "2 attempts" in record.error["error"]
    assert h.pending() == 0 and h.r.xlen(h.keys.dead) == 1


def test_heartbeat_keeps_a_live_consumer_s_jobs(h: Harness) -> None:
    h.submit()
    (d,) = h.q.read("alive", 8, 100)
    h.q.start(d, "alive", 3)
    # Heartbeats for longer than the reclaim idle time: only a stall of ~2 s between the last heartbeat and
    # the reclaim below could let the thief in, not the machine's speed.
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.5:
        h.q.heartbeat("alive", {"state": "ready"}, [d.msg_id], ttl_ms=600_000)
        time.sleep(0.1)
    h.q.heartbeat("alive", {"state": "ready"}, [d.msg_id], ttl_ms=600_000)
    assert h.q.reclaim("thief", min_idle_ms=2000) == []
    workers = h.api(lambda s: s.live_workers())
    assert [w["state"] for w in workers] == ["ready"]
    h.q.deregister("alive")
    assert h.api(lambda s: s.live_workers()) == []


def test_hand_back_requeues_without_counting_an_attempt(h: Harness) -> None:
    first, _ = h.submit()
    second, _ = h.submit()
    d1, _d2 = h.q.read("w1", 8, 100)
    h.q.start(d1, "w1", 3)
    h.q.hand_back(d1, "w1")
    record = h.q.get(first)
    assert record is not None and record.status is JobStatus.queued and record.attempts == 0
    assert h.api(lambda s: s.view(first)).queue_position == 0  # keeps its place: ordered by submission
    assert h.api(lambda s: s.view(second)).queue_position == 1
    (again,) = h.q.read("w2", 8, 100)
    assert again.job_id == first and again.msg_id != d1.msg_id


def test_fit_results_under_the_cap() -> None:
    shape = StoredShape({"obj": b"o" * 50, "glb": b"g" * 30, "stl": b"s" * 40, "ply": b"p" * 10})
    kept = fit_results([shape], cap_bytes=95, primary="obj")
    assert list(kept[0].files) == ["obj", "glb", "ply"]  # stl did not fit, ply did
    with pytest.raises(ResultTooLarge):
        fit_results([shape], cap_bytes=60, primary="obj")


def test_each_model_has_its_own_stream_positions_and_depth(h: Harness) -> None:
    other = h.queue("other")
    mine, _ = h.submit()
    theirs, _ = h.submit(model="other")
    mine2, _ = h.submit()
    assert h.api(lambda s: s.view(mine2)).queue_position == 1  # the other model's job is not ahead of it
    assert h.api(lambda s: s.view(theirs)).queue_position == 0
    assert [d.job_id for d in other.read("w-other", 8, 100)] == [theirs]  # never a job of another model
    assert [d.job_id for d in h.q.read("w-tiny", 8, 100)] == [mine, mine2]
    snap = h.api(lambda s: s.metrics([MODEL, "other", "idle"]))
    assert snap.queue_depth == {MODEL: 2, "other": 1, "idle": 0} and snap.in_flight == {MODEL: 2, "other": 1, "idle": 0}
    submitted = {split_counter(k): v for k, v in snap.counters.items()}
    assert submitted == {("generate", "submitted", MODEL): 2, ("generate", "submitted", "other"): 1}


def test_hand_back_returns_to_the_model_s_own_stream(h: Harness) -> None:
    other = h.queue("other")
    job_id, _ = h.submit(model="other")
    (d,) = other.read("w1", 8, 100)
    other.start(d, "w1", 3)
    other.hand_back(d, "w1")
    assert h.q.read("w-tiny", 8, 100) == []
    assert [again.job_id for again in other.read("w2", 8, 100)] == [job_id]
    assert h.api(lambda s: s.view(job_id)).queue_position == 0


def test_a_heartbeat_announces_the_model_and_it_stays_listed(h: Harness) -> None:
    h.q.heartbeat("w1", {"state": "loading"}, [], ttl_ms=1000)
    assert h.api(lambda s: s.model_cards()) == {}  # no card while loading
    assert [(w["model"], w["state"]) for w in h.api(lambda s: s.live_workers())] == [(MODEL, "loading")]
    card = ModelCard(name=MODEL, preset="tiny", category="chair", resolution=32, levels=1, coarse_size=12,
                     detail_size=20, has_encoder=True, has_detail=True, samplers=["ddim"], default_sampler="ddim",
                     sampler_steps={"ddim": 4})
    h.q.heartbeat("w1", {"state": "ready"}, [], ttl_ms=1000, card=card.model_dump_json())
    assert h.ready(MODEL) == 1 and h.ready("other") == 0
    h.q.deregister("w1")
    assert h.api(lambda s: s.model_cards()) == {MODEL: card}  # gone with its worker, the model stays known
    assert h.ready(MODEL) == 0


def test_a_handle_knows_its_model(h: Harness) -> None:
    job_id, _ = h.submit(model="other")
    assert h.q.handle_model(f"{job_id}.0") == "other"
    assert h.q.handle_model("A" * 22 + ".0") is None


@pytest.mark.parametrize(("value", "name"), [(None, "chair"), ("chair", "chair"), ("tiny-b", "tiny-b"),
                                             ("/some/where/nwd-chair", "nwd-chair"), ("models/x/", "x")])
def test_a_model_is_named_by_its_folder(value: str | None, name: str) -> None:
    assert model_name(value) == name
