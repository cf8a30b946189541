"""The worker loop: load the model once, take jobs from its model's stream, pack compatible ones into
batches, run them, store results; heartbeat (and announce the model's card) from a side thread; drain on
SIGTERM.

Never speaks HTTP: everything goes through :class:`worker.queue.JobQueue`.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import secrets
import signal
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import redis
from pydantic import ValidationError

from wavediff.client.contract import JOB_TYPES, JobRequest, ModelCard, is_model_name
from wavediff.client.errors import HandleModelMismatch, JobTimeout, ResultTooLarge
from wavediff.worker.protocol import JobRecord, Keys, model_name, redis_setup_problem
from wavediff.worker.queue import Delivery, JobQueue, fit_results
from wavediff.worker.runner import RUNNERS, JobInput, JobOutput, JobRunner, RunOptions, describe_error, load_pipeline
from wavediff.worker.sandbox import MeshSandbox, SandboxLimits, in_process_volume
from wavediff.worker.settings import WorkerSettings

log = logging.getLogger("wavediff.worker")
T = TypeVar("T")


@dataclass
class Pending:
    """A held delivery with its decoded job, waiting in this worker's buffer or running."""

    d: Delivery
    record: JobRecord
    request: JobRequest | None
    runner: JobRunner | None
    key: Hashable | None
    size: int
    problem: tuple[str, str] | None = None  # (error_type, message) when the job cannot run here
    done: bool = False  # canceled or vanished while running: no result is written for it
    started_at: float = 0.0
    deadline: float | None = None  # time.monotonic() past which the job fails as job_timeout

    @property
    def job_id(self) -> str:
        return self.d.job_id


class Worker:
    """One model's worker. ``sandbox`` and ``compute`` are given when several workers share a process
    (:class:`worker.shared.SharedWorker`): its owner starts and closes the sandbox, and ``compute`` lets one
    batch of any of them run at a time, taken before a job is marked running."""

    def __init__(self, settings: WorkerSettings, pipeline: Any | None = None, sandbox: MeshSandbox | None = None,
                 compute: threading.Lock | None = None) -> None:
        self.settings = settings
        self.id = f"{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(3)}"
        self.redis = redis.Redis.from_url(settings.redis_url, socket_connect_timeout=2,
                                          socket_timeout=max(10.0, settings.poll_ms / 1000 + 5),
                                          **settings.redis_options())
        self.pipe = pipeline
        self.card: ModelCard | None = pipeline.card if pipeline is not None else None
        # the stream is the model's, named before loading so that a loading worker shows its model
        self.model = self.card.name if self.card is not None else model_name(settings.model)
        self.queue = JobQueue(self.redis, Keys(settings.namespace), self.model)
        self._owns_sandbox = sandbox is None
        self.sandbox = sandbox if sandbox is not None else (
            MeshSandbox(SandboxLimits(settings.mesh_memory_mb, settings.mesh_timeout_s, settings.threads))
            if settings.mesh_sandbox else None)
        self._compute: contextlib.AbstractContextManager[Any] = (
            compute if compute is not None else contextlib.nullcontext())
        self.options = RunOptions(settings.max_batch, tuple(settings.format_list),
                                  self.sandbox.volume if self.sandbox else in_process_volume)
        self.state = "loading"
        self.jobs_done = 0
        self._stop = threading.Event()  # stop taking jobs
        self._abort = threading.Event()  # stop the running batch too, and hand it back
        self._hb_stop = threading.Event()
        self._lock = threading.Lock()
        self._held: dict[str, Delivery] = {}
        self._buffer: deque[Pending] = deque()
        self._next_reclaim = 0.0
        self._next_prune = 0.0
        self._fatal: str | None = None  # Redis refuses this worker for good (credentials, TLS): exit, say why

    # -- lifecycle -----------------------------------------------------------------------------------
    def run(self) -> int:
        """Serve until stopped; returns the process exit code."""
        if not is_model_name(self.model):
            log.error("cannot serve a model named %r: a model's name (its folder's) is 1-64 letters, digits, "
                      "'.', '_' or '-'; rename the folder", self.model)
            return 2
        problem = self._redis_problem()
        if problem:  # before loading a model for a minute, and once: no retry loop can fix a wrong password
            log.error("%s", problem)
            return 2
        self._install_signals()
        hb = threading.Thread(target=self._heartbeat_loop, name="heartbeat", daemon=True)
        hb.start()
        try:
            if self.pipe is None:
                log.info("loading model %s on %s", self.settings.model or "(bundled)", self.settings.device)
                settings = self.settings
                self.pipe = load_pipeline(settings.model, settings.device, settings.detail_backend, settings.threads,
                                          settings.precision, warm_tsdf=self.sandbox is None)
                self.card = self.pipe.card
                if self.card.name != self.model:  # model_name() and the loaded folder disagree: a bug
                    raise RuntimeError(f"loaded model {self.card.name!r}, expected {self.model!r}")
            if self.sandbox is not None and self._owns_sandbox:
                self.sandbox.start()
        except Exception as exc:  # no model, no worker: say why and exit non-zero
            error_type, message = describe_error(exc)
            if error_type == "internal_error":
                log.exception("cannot load the model")
            else:
                log.error("cannot load the model (%s): %s", error_type, message)
            self._hb_stop.set()
            self._safely(lambda: self.queue.deregister(self.id))
            return 2
        self.state = "ready"
        self._beat()
        log.info("worker %s ready: model %s, max batch %d", self.id, self.card.name if self.card else "?",
                 self.settings.max_batch)
        backoff = 0.2
        while not self._stop.is_set():
            backoff = self._turn(backoff)
        self.state = "stopping"
        self._shutdown()
        self._hb_stop.set()
        hb.join(timeout=5)
        return 2 if self._fatal else 0

    def _redis_problem(self) -> str | None:
        """A reason Redis will never accept this worker (:func:`redis_setup_problem`), or None: reachable, or
        down for now (the loop retries an outage, as when Redis starts after its workers)."""
        try:
            self.redis.ping()
        except redis.RedisError as exc:
            return redis_setup_problem(exc, self.settings.redis_url)
        return None

    def stop(self, abort: bool = False) -> None:
        """Stop taking jobs; ``abort`` also interrupts the running batch (it is handed back)."""
        if self._stop.is_set() and not abort:
            abort = True  # a second request means: now
        self._stop.set()
        if abort:
            self._abort.set()
        elif self.settings.drain_timeout_s >= 0:
            timer = threading.Timer(self.settings.drain_timeout_s, self._abort.set)
            timer.daemon = True
            timer.start()

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum: int, _frame: Any) -> None:
            log.info("signal %d: %s", signum, "aborting" if self._stop.is_set() else "draining")
            self.stop()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    def _shutdown(self) -> None:
        """Hand back every job taken but not finished, then leave the fleet."""
        while self._buffer:
            p = self._buffer.popleft()
            self._retry(functools.partial(self.queue.hand_back, p.d, self.id), "hand back")
            self._release(p.d)
        self._safely(lambda: self.queue.deregister(self.id))
        if self.sandbox is not None and self._owns_sandbox:
            self.sandbox.close()
        log.info("worker %s stopped after %d jobs", self.id, self.jobs_done)

    # -- heartbeat -----------------------------------------------------------------------------------
    def _heartbeat_loop(self) -> None:
        while True:
            self._beat()
            if self._hb_stop.wait(self.settings.heartbeat_ms / 1000):
                return

    def _beat(self) -> None:
        with self._lock:
            held = list(self._held)
        card = self.card.model_dump_json() if self.card else ""
        info = {"state": self.state, "device": self.settings.device, "host": socket.gethostname(),
                "pid": str(os.getpid()), "max_batch": str(self.settings.max_batch),
                "jobs_done": str(self.jobs_done), "card": card}
        try:
            self.queue.heartbeat(self.id, info, held, self.settings.worker_ttl_ms, card=card or None)
        except redis.RedisError:
            return
        if self.settings.heartbeat_file:  # its age says alive, its text the state: "ready" once the model is loaded
            Path(self.settings.heartbeat_file).write_text(self.state)

    def _turn(self, backoff: float) -> float:
        """One turn of the loop; returns the next back-off. After any error, entries taken but not yet
        buffered or finished are no longer heartbeaten, so they go idle and are reclaimed: a Redis outage
        between reading an entry and buffering it must not leave that job queued for ever under a live
        worker (found by the 25-minute chaos soak)."""
        try:
            self._tick()
            return 0.2
        except redis.RedisError as exc:
            problem = redis_setup_problem(exc, self.settings.redis_url)
            if problem:  # e.g. the password was rotated under a running worker: exit, its supervisor restarts it
                log.error("%s; stopping", problem)
                self._fatal = problem
                self._buffer.clear()  # no hand-back possible: the entries go idle and other workers reclaim them
                self._stop.set()
                self._abort.set()
                return backoff
            log.warning("redis unavailable (%s); retrying in %.1fs", exc, backoff)
        except Exception:  # a bug outside any job: keep serving
            log.exception("worker loop error; continuing")
        self._forget_in_flight()
        self._stop.wait(backoff)
        return min(backoff * 2, 5.0)

    # -- taking jobs ---------------------------------------------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        if now >= self._next_reclaim:
            self._next_reclaim = now + max(0.5, self.settings.reclaim_idle_ms / 2000)
            self._take(self.queue.reclaim(self.id, self.settings.reclaim_idle_ms), front=True)
        if now >= self._next_prune:
            self._next_prune = now + 60
            self.queue.prune_consumers(idle_ms=max(600_000, 10 * self.settings.reclaim_idle_ms))
        batch = self._next_batch()
        if batch and self._stop.is_set():  # stopped while waiting for jobs: hand these back unstarted
            self._buffer.extendleft(reversed(batch))
        elif batch:
            self._run_batch(batch)

    def _take(self, deliveries: list[Delivery], front: bool = False) -> None:
        for d in deliveries:
            with self._lock:
                self._held[d.msg_id] = d
            record = self.queue.get(d.job_id)
            if record is None or record.status.finished:
                self.queue.ack(d.msg_id)
                self._release(d)
                continue
            p = self._prepare(d, record)
            if front:
                self._buffer.appendleft(p)
            else:
                self._buffer.append(p)

    def _prepare(self, d: Delivery, record: JobRecord) -> Pending:
        runner, model = RUNNERS.get(record.type), JOB_TYPES.get(record.type)
        if runner is None or model is None:
            return Pending(d, record, None, None, None, 1,
                           ("unsupported_job_type", f"this worker cannot run {record.type!r} jobs"))
        try:
            known = {k: v for k, v in record.params.items() if k in model.model_fields}
            request = model.model_validate(known)
        except ValidationError as exc:
            return Pending(d, record, None, runner, None, 1, ("validation_error", str(exc)))
        assert self.card is not None  # jobs are taken only once the model is loaded
        problem = self._model_problem(record, request)
        if problem:
            return Pending(d, record, request, runner, None, 1, problem)
        return Pending(d, record, request, runner, runner.batch_key(request, self.card), request.shapes())

    def _model_problem(self, record: JobRecord, request: JobRequest) -> tuple[str, str] | None:
        """Why this worker's model cannot run the job, checked again here (the API checks at submission):
        a handle is a shape code of its own model's latent space, meaningless to another model."""
        for handle in request.handles():
            owner = self.queue.handle_model(handle)
            if owner is not None and owner != self.model:
                return (HandleModelMismatch.error_type,
                        f"shape {handle} was made by model {owner!r}; this job runs on {self.model!r}")
        return None

    def _next_batch(self) -> list[Pending]:
        """The oldest held job plus compatible ones, waiting up to ``max_wait_ms`` for more."""
        if not self._buffer:
            self._take(self.queue.read(self.id, self.settings.max_batch, self.settings.poll_ms))
        if not self._buffer:
            return []
        first = self._buffer.popleft()
        batch, size = [first], first.size
        if first.key is None:
            return batch
        deadline = time.monotonic() + self.settings.max_wait_ms / 1000
        while size < self.settings.max_batch:
            for p in list(self._buffer):
                if p.key == first.key and size + p.size <= self.settings.max_batch:
                    self._buffer.remove(p)
                    batch.append(p)
                    size += p.size
            left_ms = int((deadline - time.monotonic()) * 1000)
            if size >= self.settings.max_batch or left_ms <= 0 or len(self._buffer) >= self.settings.max_batch:
                break
            fresh = self.queue.read(self.id, self.settings.max_batch - size, left_ms)
            if not fresh:
                break
            self._take(fresh)
        return batch

    # -- running -------------------------------------------------------------------------------------
    def _run_batch(self, batch: list[Pending]) -> None:
        with self._compute:
            self._start_and_execute(batch)

    def _start_and_execute(self, batch: list[Pending]) -> None:
        started: list[Pending] = []
        for p in batch:
            outcome = self.queue.start(p.d, self.id, self.settings.max_deliveries)
            if isinstance(outcome, int):
                started.append(p)
                p.started_at = time.time()
                if self.settings.job_timeout_s > 0:
                    p.deadline = time.monotonic() + self.settings.job_timeout_s
                wait = max(0.0, p.started_at - p.record.created_at)
                self._safely(functools.partial(self.queue.observe, "queue_wait_seconds", p.record.type, wait))
            else:
                if outcome == "dead":
                    log.error("job %s dead-lettered after %d attempts", p.job_id, p.record.attempts)
                self._release(p.d)
        for p, (error_type, message) in [(p, p.problem) for p in started if p.problem]:
            started.remove(p)
            self._end(p, functools.partial(self.queue.fail, p.d, self.id, error_type, message))
        if started:
            self._execute(started)

    def _execute(self, jobs: list[Pending]) -> None:
        runner = jobs[0].runner
        assert runner is not None and self.pipe is not None
        inputs = []
        for p in jobs:
            assert p.request is not None  # a job without a request has a problem and never runs
            inputs.append(JobInput(p.job_id, p.request, p.record.params,
                                   self.queue.payload(p.job_id) if runner.uses_upload else None,
                                   {h: self.queue.handle_latent(h) for h in p.request.handles()}, p.deadline))
        size = sum(p.size for p in jobs)
        t0 = time.perf_counter()
        try:
            with self.pipe.joining(inputs[0].request.join_gaps):  # a batch shares it (its batch key)
                outputs = runner.run(self.pipe, inputs, self._progress_fn(jobs), self.options)
        except Exception as exc:
            error_type, message = describe_error(exc)
            if self._abort.is_set():
                self._hand_back(jobs)
            elif error_type == "canceled":
                self._settle_canceled(jobs)
            elif len(jobs) > 1:  # one bad job must not fail its batch-mates: rerun each alone
                log.info("batch of %d failed (%s); rerunning its jobs one by one", len(jobs), error_type)
                for p in jobs:
                    if not p.done and not self._abort.is_set():
                        self._execute([p])
                    elif not p.done:
                        self._hand_back([p])
            else:
                if error_type == "internal_error":
                    log.exception("job %s failed", jobs[0].job_id)
                self._end(jobs[0], lambda: self.queue.fail(jobs[0].d, self.id, error_type, message,
                                                       {"total": time.perf_counter() - t0}))
            return
        self._safely(lambda: self.queue.observe("batch_size", jobs[0].record.type, size))
        for stage, seconds in outputs[0].timings.items():
            self._safely(functools.partial(self.queue.observe, "stage_seconds", stage, seconds))
        for p, out in zip(jobs, outputs, strict=True):
            if not p.done:
                self._store(p, out, size, time.perf_counter() - t0)

    def _store(self, p: Pending, out: JobOutput, batch_size: int, seconds: float) -> None:
        assert p.request is not None
        try:
            shapes = fit_results(out.shapes, int(self.settings.max_result_mb * 2**20), p.request.format)
        except ResultTooLarge as exc:
            error_type, message = exc.error_type, exc.message
            self._end(p, lambda: self.queue.fail(p.d, self.id, error_type, message, out.timings))
            return
        wait = max(0.0, p.started_at - p.record.created_at)
        timings = {**out.timings, "queue_wait": wait, "total": seconds}
        self._end(p, lambda: self.queue.finish(p.d, self.id, shapes, timings=timings, batch_size=batch_size,
                                           result_ttl=self.settings.result_ttl, job_ttl=self.settings.job_ttl))
        self.jobs_done += 1

    def _progress_fn(self, jobs: list[Pending]) -> Callable[[str, int, int], bool]:
        """Report a step to every job of the batch; cancel the ones asked to stop. Returns False (stop
        sampling) when the worker aborts or no job of the batch still wants its result."""

        def progress(stage: str, step: int, total: int) -> bool:
            if self._abort.is_set():
                return False
            live = [p for p in jobs if not p.done]
            try:
                flags = self.queue.report_progress([p.job_id for p in live],
                                               {"stage": stage, "step": int(step), "total": int(total)})
            except redis.RedisError:
                return True  # progress is best effort; the result is written with retries
            now = time.monotonic()
            for p in live:
                flag = flags.get(p.job_id, "0")
                if p.deadline is not None and now > p.deadline:
                    message = (f"the job ran past this worker's limit of {self.settings.job_timeout_s:g} s per job "
                               f"(stopped at {stage} step {step}/{total}); ask for fewer shapes or steps")
                    self._end(p, functools.partial(self.queue.fail, p.d, self.id, JobTimeout.error_type, message))
                    log.info("job %s timed out at %s step %d/%d", p.job_id, stage, step, total)
                elif flag == "1":
                    self._end(p, functools.partial(self.queue.cancel_running, p.d, self.id))
                    log.info("job %s canceled at %s step %d/%d", p.job_id, stage, step, total)
                elif flag == "gone":
                    self._end(p, functools.partial(self.queue.ack, p.d.msg_id))
            return any(not p.done for p in jobs)

        return progress

    def _settle_canceled(self, jobs: list[Pending]) -> None:
        for p in jobs:
            if not p.done:
                self._end(p, functools.partial(self.queue.cancel_running, p.d, self.id))

    def _hand_back(self, jobs: list[Pending]) -> None:
        for p in jobs:
            if not p.done:
                log.info("handing back job %s", p.job_id)
                self._end(p, functools.partial(self.queue.hand_back, p.d, self.id))

    def _end(self, p: Pending, write: Callable[[], object]) -> None:
        """A terminal write for one job (retried through Redis outages), then forget its delivery."""
        p.done = True
        self._retry(write, f"update job {p.job_id}")
        self._release(p.d)

    def _forget_in_flight(self) -> None:
        """Stop heartbeating entries whose batch broke: they go idle and are reclaimed (and re-run, or
        dead-lettered after max_deliveries) instead of staying ``running`` under a live worker."""
        buffered = {p.d.msg_id for p in self._buffer}
        with self._lock:
            for msg_id in [m for m in self._held if m not in buffered]:
                del self._held[msg_id]

    def _release(self, d: Delivery) -> None:
        with self._lock:
            self._held.pop(d.msg_id, None)

    def _retry(self, fn: Callable[[], T], what: str, budget_s: float = 60.0) -> T | None:
        """Redis may be restarting: keep trying for ``budget_s``. Giving up is safe: the entry stays
        pending, goes idle and is reclaimed (the job re-runs)."""
        deadline, delay = time.monotonic() + budget_s, 0.1
        while True:
            try:
                return fn()
            except redis.RedisError as exc:
                if time.monotonic() > deadline:
                    log.error("giving up on %s: %s", what, exc)
                    return None
                time.sleep(delay)
                delay = min(delay * 2, 2.0)

    def _safely(self, fn: Callable[[], object]) -> None:
        with contextlib.suppress(redis.RedisError):
            fn()
