"""Do writes Redis has acknowledged survive ``kill -9`` of redis-server? Per appendfsync policy, under load.

    .venv/bin/python benchmarks/bench_redis_kill.py --rounds 8 --fsync everysec,always [--json OUT]

Each round starts a redis-server with an append-only file, keeps one client writing 1 MB values without
pause (the pressure that makes a background fsync slow, as the workers' GLB results do), and has another
client write small keys one by one, recording each acknowledged one; after 1–3 s it kills redis-server with
SIGKILL, restarts it on its file and counts the acknowledged keys that are missing. Redis documents that
with ``everysec`` a write may be postponed while a slow fsync runs, so a reply can come before its write;
``always`` writes and syncs before it replies. Also reports acknowledged writes per second, the cost of
each policy.

    .venv/bin/python benchmarks/bench_redis_kill.py --through-api --rounds 20 --rate 100 [--json OUT]

``--through-api`` asks the same of the service, as the chaos soak does: an API process (no worker, so the
jobs stay queued) takes ``POST /v1/generate`` at a fixed rate, open loop, with the same 1 MB pressure beside
it, and every 202's job id must still answer 200 after redis-server is killed and restarted under the API.
The API stays up across rounds, reconnecting each time, as in a deployment.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import random
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import redis
from service_stack import RUN_DIR

from wavediff.server.embedded import RedisServer, free_port


@contextlib.contextmanager
def blob_pressure(port: int, seed: int) -> Iterator[None]:
    """A client writing 1 MB values without pause (what a worker's GLB results do to the append-only file)
    until the block ends or Redis dies."""
    big = redis.Redis(port=port)
    stop = threading.Event()

    def pressure() -> None:
        blob, k = random.Random(seed).randbytes(1 << 20), 0
        while not stop.is_set():
            try:
                big.set(f"blob{k % 64}", blob)
            except redis.RedisError:
                return
            k += 1

    thread = threading.Thread(target=pressure)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def kill9(server: RedisServer) -> None:
    assert server.proc is not None
    server.proc.kill()
    server.proc.wait()


def one_round(fsync: str, workdir: Path, seed: int) -> dict[str, Any]:
    server = RedisServer(workdir=workdir, appendonly=True, fsync=fsync).start()
    small = redis.Redis(port=server.port)
    acked = 0
    with blob_pressure(server.port, seed):
        t0 = time.monotonic()
        kill_at = t0 + random.Random(seed).uniform(1.0, 3.0)
        while time.monotonic() < kill_at:
            small.set(f"job{acked}", b"x" * 200)
            acked += 1
        seconds = time.monotonic() - t0
        kill9(server)
    server.restart()
    check = redis.Redis(port=server.port)
    missing = sum(not check.exists(f"job{i}") for i in range(acked))
    server.stop()
    return {"fsync": fsync, "acked": acked, "missing": missing, "acked_per_s": acked / seconds}


async def _submit_until(client: aiohttp.ClientSession, rate: float, stop_at: float) -> tuple[list[str], int]:
    """POST /v1/generate at ``rate`` per s (open loop) until ``stop_at``: the accepted ids, and the count
    of requests refused (503 while Redis is down, or a transport error)."""
    accepted: list[str] = []
    refused = 0

    async def one(i: int) -> None:
        nonlocal refused
        try:
            async with client.post("/v1/generate", json={"n": 1, "steps": 1, "seed": i}) as resp:
                if resp.status == 202:
                    accepted.append((await resp.json())["job_id"])
                else:
                    refused += 1
        except (aiohttp.ClientError, asyncio.TimeoutError):
            refused += 1

    tasks, t0, i = [], time.monotonic(), 0
    while time.monotonic() < stop_at:
        tasks.append(asyncio.create_task(one(i)))
        i += 1
        await asyncio.sleep(max(0.0, t0 + i / rate - time.monotonic()))
    await asyncio.gather(*tasks)
    return accepted, refused


async def _known(client: aiohttp.ClientSession, ids: list[str]) -> int:
    """How many of ``ids`` the API still knows (200), once it answers other than 503 again."""
    known = 0
    for job_id in ids:
        for _ in range(200):
            async with client.get(f"/v1/jobs/{job_id}") as resp:
                if resp.status != 503:
                    known += resp.status == 200
                    break
            await asyncio.sleep(0.1)
        else:
            raise SystemExit("the API did not reconnect to the restarted redis-server within 20 s")
    return known


def api_rounds(fsync: str, workdir: Path, rounds: int, rate: float) -> list[dict[str, Any]]:
    """``rounds`` kills of one redis-server under one API process, each with its own accepted jobs."""
    server = RedisServer(workdir=workdir, appendonly=True, fsync=fsync).start()
    port = free_port()
    api = subprocess.Popen([sys.executable, "-m", "wavediff.server", "--redis-url", server.url, "--port", str(port),
                            "--model", "tiny", "--max-queue", "1000000", "--log-level", "warning"],
                           cwd=RUN_DIR, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rows = []

    async def run() -> None:
        timeout = aiohttp.ClientTimeout(total=30)
        async with aiohttp.ClientSession(f"http://127.0.0.1:{port}", timeout=timeout) as client:
            for _ in range(100):
                with contextlib.suppress(aiohttp.ClientError):
                    async with client.get("/healthz") as resp:
                        if resp.status == 200:
                            break
                await asyncio.sleep(0.1)
            for r in range(rounds):
                rng = random.Random(r)
                with blob_pressure(server.port, r):
                    kill_in = rng.uniform(1.0, 3.0)
                    loop = asyncio.get_running_loop()
                    # the kill lands while requests are in flight: submitting goes on 0.5 s past it
                    killer = loop.call_later(kill_in, kill9, server)
                    accepted, refused = await _submit_until(client, rate, time.monotonic() + kill_in + 0.5)
                    killer.cancel()
                server.restart()
                known = await _known(client, accepted)
                rows.append({"fsync": fsync, "round": r, "accepted": len(accepted), "refused": refused,
                             "missing": len(accepted) - known})
                print(json.dumps(rows[-1]), flush=True)

    try:
        asyncio.run(run())
    finally:
        api.terminate()
        api.wait(timeout=30)
        server.stop()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--fsync", default="everysec,always")
    ap.add_argument("--through-api", action="store_true", help="submit jobs through an API process")
    ap.add_argument("--rate", type=float, default=100.0, help="--through-api: POSTs per second")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows: list[dict[str, Any]] = []
    policies = args.fsync.split(",")
    with tempfile.TemporaryDirectory(prefix="wavediff-redis-kill-") as tmp:
        for fsync in policies:
            if args.through_api:
                rows += api_rounds(fsync, Path(tmp) / fsync, args.rounds, args.rate)
                continue
            for r in range(args.rounds):
                rows.append(one_round(fsync, Path(tmp) / f"{fsync}{r}", seed=r))
                print(json.dumps(rows[-1]), flush=True)
    if args.through_api:
        print("| appendfsync | kills | accepted jobs (202) | refused (503 or no answer) | unknown after restart |")
        print("|---|---|---|---|---|")
        for fsync in policies:
            mine = [r for r in rows if r["fsync"] == fsync]
            print(f"| {fsync} | {len(mine)} | {sum(r['accepted'] for r in mine)} | "
                  f"{sum(r['refused'] for r in mine)} | {sum(r['missing'] for r in mine)} |")
    else:
        print("| appendfsync | rounds | acknowledged writes | missing after kill -9 | acknowledged per s (median) |")
        print("|---|---|---|---|---|")
        for fsync in policies:
            mine = [r for r in rows if r["fsync"] == fsync]
            rates = sorted(r["acked_per_s"] for r in mine)
            print(f"| {fsync} | {len(mine)} | {sum(r['acked'] for r in mine)} | {sum(r['missing'] for r in mine)} | "
                  f"{rates[len(rates) // 2]:.0f} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
