"""docker/compose.yaml brought up with podman-compose (PyPI): Redis with its append-only file on a named
volume, the API, 2 worker replicas; tested from the host through the SDK against the published port.
The tests share one stack and run in file order; each leaves it with 2 ready workers for the next, and the
last takes it down and checks that nothing is left behind.

Redis is the wavediff image's own redis-server (WAVEDIFF_REDIS_IMAGE): no registry is reachable here. The
workers reclaim a dead replica's job after 6 s without its heartbeats (WAVEDIFF_RECLAIM_IDLE_MS) instead of
the default 30 s, and run one torch thread each on this 2-core machine."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import pytest
from podman_stack import (
    IMAGE,
    Compose,
    assert_all_succeeded,
    hostname,
    podman,
    ready_workers,
    record,
    wait_final,
    wait_until,
)

from wavediff.client import Client, JobStatus
from wavediff.server.embedded import free_port

pytestmark = pytest.mark.slow

PROJECT = f"wavediff-test-{os.getpid()}"
LONG_STEPS = 40  # a generate job of 10 to 20 s here: long enough to kill its worker mid-run


@pytest.fixture(scope="module")
def stack() -> Iterator[Compose]:
    compose = Compose(PROJECT, {
        "WAVEDIFF_IMAGE": IMAGE, "WAVEDIFF_REDIS_IMAGE": IMAGE, "WAVEDIFF_PUBLISH": f"127.0.0.1:{free_port()}",
        "WAVEDIFF_THREADS": "1", "WAVEDIFF_RECLAIM_IDLE_MS": "6000"})
    t0 = time.monotonic()
    try:
        compose("up", "-d")
        with Client(compose.url) as client:
            wait_until(lambda: ready_workers(client) == 2, 600, "2 ready workers")
        record(f"podman-compose up -> 2 ready workers: {time.monotonic() - t0:.1f} s")
        yield compose
    finally:
        if compose.containers():  # the last test took it down, unless an earlier one failed
            print(compose("logs", check=False).stdout[-8000:])
            compose("down", "-v", "--remove-orphans", check=False)
        for volume in compose.volumes() - compose.volumes_before:
            podman("volume", "rm", "-f", volume, check=False)


@pytest.fixture
def client(stack: Compose) -> Iterator[Client]:
    with Client(stack.url, timeout=60) as c:
        yield c


def distinct_jobs(client: Client, n: int, seed: int, steps: int) -> list[str]:
    """``n`` generate jobs, each with its own step count (``steps``, ``steps + 1``, ...), so that no two
    share a batch: each job stays queued until a worker is free for it alone."""
    return [client.generate(n=1, seed=seed + i, steps=steps + i).id for i in range(n)]


def test_services_are_up_and_their_healthchecks_pass(stack: Compose) -> None:
    services = {str((c["Labels"] or {})["io.podman.compose.service"]) for c in stack.containers(running=True)}
    assert services == {"redis", "api", "worker"}
    workers = stack.containers("worker", running=True)
    assert len(workers) == 2
    for c in workers:
        assert podman("inspect", "--format", "{{.HostConfig.Init}}", str(c["Id"])).stdout.strip() == "true"
    # compose.yaml's healthchecks, run on demand (no systemd here to run podman's health timers)
    for c in stack.containers(running=True):
        check = podman("healthcheck", "run", str(c["Id"]), check=False)
        assert check.returncode == 0, (c["Names"], check.stdout, check.stderr)


def test_generate_and_invert_upload_succeed_and_their_glbs_load(client: Client) -> None:
    gen = client.generate(n=1, seed=21, steps=4)
    gen.wait(timeout=300, progress=False)
    assert len(gen.mesh().faces) > 0
    # the generated chair's GLB, uploaded back for inversion
    inv = client.invert(gen.result(), filename="chair.glb", seed=1, steps=2, refine_steps=2)
    info = inv.wait(timeout=300, progress=False)
    assert info.type == "invert" and info.results
    assert len(inv.mesh().faces) > 0


def test_sse_progress_arrives(client: Client) -> None:
    job = client.generate(n=1, seed=22, steps=8)
    events = list(job.events())
    assert events[-1].status is JobStatus.succeeded, events[-1]
    progress = {(e.progress.stage, e.progress.step) for e in events if e.progress is not None}
    assert len(progress) >= 2, [e.progress for e in events]


def test_kill_9_of_the_worker_running_a_job_finishes_it_on_the_other(stack: Compose, client: Client) -> None:
    job = client.generate(n=1, seed=23, steps=LONG_STEPS)

    def running_with_progress() -> str | None:
        info = job.status()
        assert not info.status.finished, f"finished before its worker could be killed: {info}"
        return info.worker if info.status is JobStatus.running and info.progress else None

    worker_id = wait_until(running_with_progress, 300, "the job to run")
    assert worker_id is not None
    workers = {hostname(str(c["Id"])): str(c["Id"]) for c in stack.containers("worker")}
    victim_host = next(h for h in workers if worker_id.startswith(f"{h}-"))
    victim = workers[victim_host]
    podman("kill", "--signal", "KILL", victim)
    stack.stop_for_good(victim)  # so that only the other replica can take the job over
    info = wait_final(client, [job.id], 300)[job.id]
    assert info.status is JobStatus.succeeded, info
    assert info.worker and not info.worker.startswith(f"{victim_host}-"), (info.worker, victim_host)
    assert info.attempts >= 2, info
    assert len(job.mesh().faces) > 0
    podman("start", victim)
    wait_until(lambda: ready_workers(client) == 2, 300, "the killed replica back")


def test_redis_restart_mid_queue_loses_no_accepted_job(stack: Compose, client: Client) -> None:
    ids = distinct_jobs(client, 12, seed=100, steps=3)

    def some_done_some_queued() -> bool:
        infos = [client.job(i).status() for i in ids]
        done = sum(i.status.finished for i in infos)
        assert done < len(ids), "the queue drained before Redis could be restarted"
        return done >= 1 and any(i.status is JobStatus.queued for i in infos)

    wait_until(some_done_some_queued, 300, "a queue half worked")
    podman("restart", "-t", "0", stack.container("redis"))  # SIGKILL: only the fsync'ed append-only file
    done = wait_final(client, ids, 600)
    assert_all_succeeded(done)
    for job_id in ids:
        assert len(client.job(job_id).mesh().faces) > 0
    wait_until(lambda: ready_workers(client) == 2, 120, "both workers back on Redis")


def test_scaling_workers_2_3_1_with_jobs_queued_loses_nothing(stack: Compose, client: Client) -> None:
    ids = distinct_jobs(client, 8, seed=200, steps=6)
    stack.scale_workers(3)
    wait_until(lambda: ready_workers(client) == 3, 300, "3 ready workers")
    # more work, so that the replicas going away hold some: running, buffered or queued
    ids += distinct_jobs(client, 8, seed=300, steps=6)
    stack.scale_workers(1)
    assert len(stack.containers("worker")) == 1
    done = wait_final(client, ids, 900)
    assert_all_succeeded(done)
    assert ready_workers(client) == 1
    record(f"scaling 2->3->1: {len(ids)} jobs ran on {len({d.worker for d in done.values()})} worker processes")


def test_down_leaves_no_container_network_or_anonymous_volume(stack: Compose) -> None:
    assert stack.networks(), "the project's network"
    stack("down", "--remove-orphans")
    assert stack.containers() == []
    assert stack.networks() == set()
    left = stack.volumes() - stack.volumes_before
    assert left <= {f"{stack.project}_redis-data"}, f"anonymous volumes left: {left}"
    # the named volume (Redis's append-only file) is kept by design; `down -v` removes it
    stack("down", "-v")
    assert stack.volumes() - stack.volumes_before == set()
