"""What one Redis holds: its own CPU per job, the bytes each job's result keeps in memory and writes to the
append-only file, and the jobs/s that follow, measured on the real protocol code with no model in the way.

Each job goes through what the service does to Redis: the API's submit (its Lua script), a worker's
XREADGROUP, job read, start, ``--progress`` progress reports (one per sampling step of a one-job batch, the
most), the finish transaction storing a ``--result-kb`` GLB plus a small latent, the client's ``--polls``
status views and one result download. API calls go through :class:`wavediff.server.store.AsyncJobStore`, the
worker's through :class:`wavediff.worker.queue.JobQueue`, against a private redis-server with the
append-only file and ``appendfsync always`` (the chart's and embedded serve's setting).

Redis runs commands on one thread, so its ceiling is one core: jobs/s per Redis core = 1 / (Redis CPU per
job), read from Redis's own INFO counters (used_cpu_user + used_cpu_sys), not from this process, whose
Python clients on a shared 2-core machine are far slower than Redis. The wall-clock rate here is printed too,
as a lower bound.

    python benchmarks/bench_redis_capacity.py --jobs 400 --result-kb 301,0
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import secrets
import threading
import time
from pathlib import Path
from typing import Any

import redis
import redis.asyncio as aioredis

from wavediff.server.embedded import RedisServer
from wavediff.server.store import AsyncJobStore
from wavediff.worker.protocol import Keys
from wavediff.worker.queue import JobQueue, StoredShape


def _info(client: redis.Redis) -> dict[str, float]:
    info = client.info()
    return {"cpu_s": float(info["used_cpu_user"]) + float(info["used_cpu_sys"]),
            "memory": float(info["used_memory"]), "aof": float(info.get("aof_current_size", 0))}


def _worker(url: str, ns: str, total: int, done: list[str], lock: threading.Lock, result: bytes,
            progress: int) -> None:
    q = JobQueue(redis.Redis.from_url(url), Keys(ns), "chair")
    q.ensure_group()
    wid = f"bench-{threading.get_ident()}"
    while True:
        with lock:
            if len(done) >= total:
                return
        for d in q.read(wid, 1, 200):
            if q.get(d.job_id) is None or q.start(d, wid, 3) in ("skip", "dead"):
                continue
            for step in range(progress):
                q.report_progress([d.job_id], {"stage": "sampling", "step": step + 1, "total": progress})
            q.finish(d, wid, [StoredShape({"glb": result}, secrets.token_bytes(2048), {"seed": 1})],
                     timings={"sampling": 0.0}, batch_size=1, result_ttl=3600, job_ttl=86400)
            with lock:
                done.append(d.job_id)


async def _polls(store: AsyncJobStore, job_id: str, polls: int, gate: asyncio.Semaphore) -> None:
    """A client polling its job's status while it waits (``gate``: 32 requests at once, as a bounded pool)."""
    for _ in range(polls):
        async with gate:
            await store.view(job_id)
        await asyncio.sleep(0.01)


async def _download(store: AsyncJobStore, job_id: str, gate: asyncio.Semaphore) -> None:
    async with gate:
        ok, data = await store.result_file(job_id, 0, "glb")
    assert ok and data is not None


async def run(url: str, jobs: int, result_kb: int, polls: int, progress: int, workers: int) -> dict[str, Any]:
    ns = f"bench{secrets.token_hex(3)}"
    sync = redis.Redis.from_url(url)
    store = AsyncJobStore(aioredis.Redis.from_url(url), Keys(ns))
    result = os.urandom(result_kb * 1024)
    done: list[str] = []
    lock = threading.Lock()
    before, t0 = _info(sync), time.perf_counter()
    threads = [threading.Thread(target=_worker, args=(url, ns, jobs, done, lock, result, progress), daemon=True)
               for _ in range(workers)]
    for t in threads:
        t.start()
    clients, gate = [], asyncio.Semaphore(32)
    for i in range(jobs):
        job_id = f"bench{i:06d}{secrets.token_hex(4)}"
        await store.submit(job_id, "generate", {"seed": i, "steps": progress}, model="chair", job_ttl=86400,
                           max_queue=10**6)
        clients.append(asyncio.create_task(_polls(store, job_id, polls, gate)))
    await asyncio.gather(*clients)
    while len(done) < jobs:
        await asyncio.sleep(0.05)
    await asyncio.gather(*(_download(store, j, gate) for j in done))
    wall = time.perf_counter() - t0
    for t in threads:
        t.join()
    after = _info(sync)
    last, keys = done[-1], Keys(ns)
    held = {"job_hash": sync.memory_usage(keys.job(last)), "result_hash": sync.memory_usage(keys.result(last, 0))}
    cpu_ms = (after["cpu_s"] - before["cpu_s"]) * 1000 / jobs
    report = {"jobs": jobs, "result_kb": result_kb, "polls": polls, "progress_reports": progress,
              "workers": workers, "wall_s": round(wall, 2), "wall_jobs_per_s": round(jobs / wall, 1),
              "redis_cpu_ms_per_job": round(cpu_ms, 3),
              "jobs_per_s_per_redis_core": round(1000 / cpu_ms) if cpu_ms else None,
              "memory_bytes_per_job": round((after["memory"] - before["memory"]) / jobs),
              "aof_bytes_per_job": round((after["aof"] - before["aof"]) / jobs),
              "memory_usage_of_one_job": held}
    await store.redis.aclose()
    sync.close()
    return report


def _cpu_model() -> str:
    """lscpu's "Model name" (from /proc/cpuinfo), for the results table."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=400)
    ap.add_argument("--result-kb", default="301,0", help="GLB bytes per result, comma-separated runs (301: a chair)")
    ap.add_argument("--polls", type=int, default=3, help="status views per job")
    ap.add_argument("--progress", type=int, default=50, help="progress reports per job (sampling steps)")
    ap.add_argument("--workers", type=int, default=4, help="worker threads")
    ap.add_argument("--fsync", default="always", choices=["always", "everysec"])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    server = RedisServer(appendonly=True, fsync=args.fsync).start()
    server_version = redis.Redis.from_url(server.url).info()["redis_version"]
    try:
        runs = [asyncio.run(run(server.url, args.jobs, int(kb), args.polls, args.progress, args.workers))
                for kb in args.result_kb.split(",")]
    finally:
        server.stop()
    out = {"benchmark": "bench_redis_capacity", "date": time.strftime("%Y-%m-%d"), "fsync": args.fsync,
           "machine": _cpu_model(), "redis": server_version, "runs": runs}
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
