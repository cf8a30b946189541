"""Worker and Redis failures, end to end: kill -9 mid-job, SIGTERM (hand-back on a second signal,
drain on one), and a Redis restart under a live API and worker. Real processes throughout.

The tests share three workers started together (their torch imports overlap) and use them up in
order: kill -9 takes one, the hand-back test stops another, the drain test the last.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from wavediff.client import Client, JobStatus
from wavediff.client.errors import JobNotFound, NotReady, RedisUnavailable

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow

# Jobs a test must catch while they run: 1000 steps take 20-45 s on the tiny model on this 2-core CPU, and
# 200 steps several seconds, so a poll every 50 ms sees them running on any machine; the jobs that must
# finish take 200, the ones that are held (and then canceled) 1000.
HOLD_STEPS, FINISH_STEPS = 1000, 200


@pytest.fixture(scope="module")
def stack(make_stack: Any) -> Any:
    s = make_stack()
    for _ in range(3):
        s.add_worker(wait=False)
    s.wait_ready(3)
    return s


@pytest.fixture
def client(stack: Any) -> Iterator[Client]:
    with Client(stack.url, timeout=30) as c:
        yield c


def _running(stack: Any, job: Any) -> Any:
    def check() -> Any:
        info = job.status()
        return info.status is JobStatus.running and info.progress and info.progress.step >= 1 and info

    return stack.wait_until(check, 60, f"job {job.id} to be running")


def _alive(stack: Any) -> list[Any]:
    return [w for w in stack.workers if w.alive()]


def test_kill9_mid_job_and_another_worker_finishes_it(stack: Any, client: Client) -> None:
    job = client.generate(seed=21, steps=FINISH_STEPS)
    victim = stack.worker_by_id(_running(stack, job).worker)
    victim.kill9()
    info = job.wait(timeout=90, progress=False)  # reclaimed after --reclaim-idle-ms and re-run
    assert info.status is JobStatus.succeeded and info.attempts == 2
    assert stack.worker_by_id(info.worker) is not victim and len(job.mesh().faces) > 0


def test_second_sigterm_hands_the_job_back(stack: Any, client: Client) -> None:
    assert len(_alive(stack)) == 2
    job = client.generate(seed=23, steps=HOLD_STEPS)
    holder = stack.worker_by_id(_running(stack, job).worker)
    holder.proc.send_signal(signal.SIGTERM)
    stack.wait_until(lambda: "draining" in holder.log_text(), 30, "the first signal to be handled")
    holder.proc.send_signal(signal.SIGTERM)  # the second means: now (signals do not queue, hence the wait)
    assert holder.proc.wait(timeout=60) == 0
    assert "handing back job" in holder.log_text()
    info = _running(stack, job)  # the other worker picks it up from the queue
    assert info.attempts == 1  # the handed-back attempt did not count
    assert stack.worker_by_id(info.worker) is not holder
    assert job.cancel().cancel_requested
    final = stack.wait_until(lambda: (i := job.status()).status.finished and i, 60, "the cancel to land")
    assert final.status is JobStatus.canceled


def test_redis_restart_is_503_then_recovers(stack: Any, client: Client) -> None:
    assert client.ready()["workers"] == 1
    running = client.generate(seed=24, steps=HOLD_STEPS)
    _running(stack, running)
    stack.redis.stop()
    for call in (running.status, lambda: client.generate(seed=1, steps=1), client.ready):
        with pytest.raises(RedisUnavailable) as err:
            call()
        assert err.value.status_code == 503 and err.value.error_type == "redis_unavailable"
    assert httpx.get(f"{stack.url}/healthz").status_code == 200
    stack.redis.start()  # same port, empty (no persistence): the running job is gone with it
    stack.wait_until(lambda: _submit_ok(client), 30, "the API to accept jobs again")
    stack.wait_ready(1, timeout=30)  # the worker re-registered by itself
    fresh = client.generate(seed=25, steps=2)
    assert fresh.wait(timeout=90, progress=False).status is JobStatus.succeeded
    with pytest.raises(JobNotFound):
        running.status()
    assert len(_alive(stack)) == 1


def test_sigterm_finishes_the_running_job_then_exits(stack: Any, client: Client) -> None:
    (worker,) = _alive(stack)
    job = client.generate(seed=22, steps=FINISH_STEPS)
    _running(stack, job)
    worker.proc.send_signal(signal.SIGTERM)
    assert worker.proc.wait(timeout=90) == 0
    info = job.status()
    assert info.status is JobStatus.succeeded and info.attempts == 1
    assert "draining" in worker.log_text()
    with pytest.raises(NotReady):
        client.ready()  # it deregistered on the way out


def _submit_ok(client: Client) -> bool:
    try:
        client.generate(seed=2, steps=1)
        return True
    except RedisUnavailable:
        return False
