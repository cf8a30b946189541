"""CPU seconds per request, of the API and of the HTTP client, for httpx and aiohttp side by side.

    .venv/bin/python benchmarks/bench_api_cpu.py [--requests 2000] [--rounds 2] [--json OUT]

A private redis-server (no append-only file) and the API (``service_stack.api_stack``), no worker. One job
is submitted, then each round sends ``--requests`` ``GET /v1/jobs/{id}`` of it in concurrent batches of 8,
once with an httpx ``AsyncClient`` and once with an aiohttp ``ClientSession``, alternating. The client's CPU
is this process's; the API's is read from ``/proc/<pid>/stat`` before and after. Why it matters: at a
fixed request rate on a 2-core machine, the load generator's CPU is taken from the API and the worker
(``bench_api.py`` uses aiohttp for that reason).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

import aiohttp
import httpx
from service_stack import api_stack

BATCH = 8


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def with_httpx(url: str, path: str, n: int) -> None:
    async with httpx.AsyncClient(base_url=url) as client:
        for _ in range(n // BATCH):
            await asyncio.gather(*(client.get(path) for _ in range(BATCH)))


async def with_aiohttp(url: str, path: str, n: int) -> None:
    async with aiohttp.ClientSession(url) as client:
        async def one() -> None:
            async with client.get(path) as resp:
                await resp.read()

        for _ in range(n // BATCH):
            await asyncio.gather(*(one() for _ in range(BATCH)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    clients: dict[str, Callable[[str, str, int], Awaitable[None]]] = {"httpx": with_httpx, "aiohttp": with_aiohttp}
    rows = []
    with api_stack([], redis_fsync=None) as (_, url, api_pid):
        job = httpx.post(f"{url}/v1/generate", json={"n": 1, "steps": 1}).json()["job_id"]
        for k in range(args.rounds):
            for name, run in clients.items():
                c0, a0, t0 = time.process_time(), process_cpu_s(api_pid), time.perf_counter()
                asyncio.run(run(url, f"/v1/jobs/{job}", args.requests))
                n = args.requests
                rows.append({"round": k, "client": name, "client_cpu_ms": 1e3 * (time.process_time() - c0) / n,
                             "api_cpu_ms": 1e3 * (process_cpu_s(api_pid) - a0) / n,
                             "wall_ms": 1e3 * (time.perf_counter() - t0) / n})
                print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in rows[-1].items()}),
                      flush=True)
    for name in clients:
        mine = [r for r in rows if r["client"] == name]
        print(f"{name:8s} client CPU {min(r['client_cpu_ms'] for r in mine):.2f} ms/request, API CPU "
              f"{min(r['api_cpu_ms'] for r in mine):.2f} ms/request (best of {len(mine)})")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
