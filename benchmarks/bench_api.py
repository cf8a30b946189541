"""Open-loop load on the API while a worker runs real jobs: latency percentiles per route, errors, 429s.

Requests leave on a fixed schedule (rate r: request i at t0 + i/r) whether or not earlier ones have
answered, and each latency is measured from its scheduled time, so a stalled server shows up as latency
instead of as a lower request rate (no coordinated omission). The mix is POST /v1/generate and
GET /v1/jobs/{id} of jobs already submitted. Once the queue bound is reached, POST must answer 429 with
Retry-After; those are counted apart from errors.

    python benchmarks/bench_api.py --rate 200 --duration 60               # own redis + API + tiny worker
    python benchmarks/bench_api.py --rate 200 --duration 60 --model chair # the bundled chair model's worker
    python benchmarks/bench_api.py --url http://127.0.0.1:8000 ...        # an existing deployment
    python benchmarks/bench_api.py --sweep 100,200,400,800 --duration 20  # the highest sustained rate
    python benchmarks/bench_api.py --worker-nice 19 ...                   # the worker at low CPU priority
    python benchmarks/bench_api.py --worker-nice 19 --worker-idle ...     # ... and under SCHED_IDLE
    python benchmarks/bench_api.py --http-parser httptools,h11 ...         # both of uvicorn's parsers in turn
    python benchmarks/bench_api.py --loop uvloop,asyncio ...               # both event loops in turn
    python benchmarks/bench_api.py --redis-fsync always,everysec,none ... # Redis durability's cost
    python benchmarks/bench_api.py --worker-formats glb,obj,ply,stl,off  # the worker storing all five formats

Redis keeps an append-only file synced on every write (``--redis-fsync always``), as embedded ``wavediff
serve`` runs it.

The load comes from aiohttp, which costs about a tenth of httpx's client CPU per request
(``benchmarks/bench_api_cpu.py``); at 200 requests/s httpx took 40% of a core from the two that the API
and the worker share, and fell behind its own schedule.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import statistics
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import aiohttp

TARGETS_MS = {"POST /v1/generate": 50.0, "GET /v1/jobs/{id}": 20.0}  # p99 targets


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    qs = statistics.quantiles(values, n=100, method="inclusive") if len(values) > 1 else [values[0]] * 99
    return {"p50": qs[49], "p95": qs[94], "p99": qs[98], "max": max(values)}


async def run_load(url: str, rate: float, duration: float, post_share: float, seed: int = 0,
                   headers: dict[str, str] | None = None, warmup: float = 0.0) -> dict[str, Any]:
    """Fire ``rate`` requests/s for ``warmup`` + ``duration`` s; returns counts and latency percentiles (ms)
    per route of the last ``duration`` s (the warm-up's requests are sent on the same schedule, not counted)."""
    rng = random.Random(seed)
    connector = aiohttp.TCPConnector(limit=512)
    timeout = aiohttp.ClientTimeout(total=30)
    job_ids: list[str] = []
    lat: dict[str, list[float]] = {"POST /v1/generate": [], "GET /v1/jobs/{id}": []}
    counts: dict[str, dict[str, int]] = {k: {} for k in lat}
    retry_after_missing = 0
    late_starts: list[float] = []
    async with aiohttp.ClientSession(url, connector=connector, timeout=timeout, headers=headers) as client:
        while True:  # one id to poll from the start (the queue may still be full from an earlier rate)
            async with client.post("/v1/generate", json={"n": 1, "steps": 1}) as seeded:
                if seeded.status == 202:
                    job_ids.append((await seeded.json())["job_id"])
                    break
                wait = float(seeded.headers.get("retry-after", 1))
            await asyncio.sleep(wait)

        n_warm = int(rate * warmup)

        async def one(i: int, scheduled: float) -> None:
            nonlocal retry_after_missing
            post = rng.random() < post_share
            route = "POST /v1/generate" if post else "GET /v1/jobs/{id}"
            if i >= n_warm:
                late_starts.append(time.perf_counter() - scheduled)
            try:
                if post:
                    request = client.post("/v1/generate", json={"n": 1, "steps": 1, "seed": i})
                else:
                    request = client.get(f"/v1/jobs/{rng.choice(job_ids)}")
                async with request as resp:
                    body = await resp.read()
                    code = str(resp.status)
                    if post and resp.status == 202:
                        job_ids.append(json.loads(body)["job_id"])
                    if resp.status == 429 and "retry-after" not in resp.headers:
                        retry_after_missing += 1
            except (aiohttp.ClientError, asyncio.TimeoutError) as exc:
                code = type(exc).__name__
            if i < n_warm:
                return
            lat[route].append((time.perf_counter() - scheduled) * 1000)
            counts[route][code] = counts[route].get(code, 0) + 1

        tasks = []
        t0 = time.perf_counter()
        n = int(rate * duration)
        for i in range(n_warm + n):
            scheduled = t0 + i / rate
            delay = scheduled - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            tasks.append(asyncio.create_task(one(i, scheduled)))
        await asyncio.gather(*tasks)
        elapsed = time.perf_counter() - t0 - warmup
    report: dict[str, Any] = {"rate": rate, "duration_s": duration, "warmup_s": warmup, "requests": n,
                              "elapsed_s": round(elapsed, 2),
                              "achieved_rate": round(n / elapsed, 1), "routes": {}}
    for route, values in lat.items():
        codes = counts[route]
        errors = sum(v for k, v in codes.items() if not (k.startswith("2") or k == "429"))
        report["routes"][route] = {"count": len(values), "codes": codes, "errors": errors,
                                   "latency_ms": {k: round(v, 2) for k, v in _percentiles(values).items()},
                                   "p99_target_ms": TARGETS_MS[route]}
    report["429_without_retry_after"] = retry_after_missing
    report["client_lag_ms_p99"] = round(_percentiles([x * 1000 for x in late_starts]).get("p99", 0.0), 2)
    return report


def _meets(report: dict[str, Any]) -> bool:
    return all(r["errors"] == 0 and r["latency_ms"].get("p99", 1e9) <= r["p99_target_ms"]
               for r in report["routes"].values()) and report["429_without_retry_after"] == 0


def _print(report: dict[str, Any]) -> None:
    print(f"rate {report['rate']:g}/s for {report['duration_s']:g} s: {report['requests']} requests, "
          f"achieved {report['achieved_rate']}/s, client lag p99 {report['client_lag_ms_p99']} ms")
    for route, r in report["routes"].items():
        lat = r["latency_ms"]
        print(f"  {route:20s} n={r['count']:5d} p50 {lat.get('p50', 0):7.2f}  p95 {lat.get('p95', 0):7.2f}  "
              f"p99 {lat.get('p99', 0):7.2f} ms (target {r['p99_target_ms']:g})  codes {r['codes']}  "
              f"errors {r['errors']}")
    print(f"  429 without Retry-After: {report['429_without_retry_after']};  meets targets: {_meets(report)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--url", help="an existing API; default: start redis + API + one worker here")
    ap.add_argument("--model", default=None, help="the worker's model (default: a tiny random model)")
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--post-share", type=float, default=0.5, help="share of requests that are POST /v1/generate")
    ap.add_argument("--warmup", type=float, default=10.0,
                    help="seconds of load before the measured --duration (sent, not counted)")
    ap.add_argument("--sweep", default="", help="comma-separated rates: report each, then the highest that met")
    ap.add_argument("--worker-nice", type=int, default=0,
                    help="run the worker under nice N (a CPU-bound worker beside its API)")
    ap.add_argument("--worker-idle", action="store_true",
                    help="run the worker under the SCHED_IDLE policy (chrt --idle 0): it runs only when no "
                         "other task wants the CPU")
    ap.add_argument("--http-parser", default="auto",
                    help="the API's parser (auto, httptools, h11); comma-separated: one full run per parser")
    ap.add_argument("--loop", default="auto",
                    help="the API's event loop (auto, uvloop, asyncio); comma-separated: one full run per loop")
    ap.add_argument("--redis-fsync", default="always",
                    help="Redis's appendfsync (always, as embedded serve runs it; everysec; none: no append-only "
                         "file); comma-separated: one full run per value")
    ap.add_argument("--worker-formats", default=None,
                    help="the worker's --formats (default: its own, glb; glb,obj,ply,stl,off stores all five)")
    ap.add_argument("--json", type=Path, help="write the reports here")
    args = ap.parse_args()
    reports = []
    for fsync in args.redis_fsync.split(","):
        for loop in args.loop.split(","):
            for parser in args.http_parser.split(","):
                reports += run_stack(args, parser, loop, None if fsync == "none" else fsync)
    if args.json:
        args.json.write_text(json.dumps(reports, indent=1))


def run_stack(args: argparse.Namespace, parser: str, loop: str, fsync: str | None) -> list[dict[str, Any]]:
    rates = [float(r) for r in args.sweep.split(",") if r] or [args.rate]
    with ExitStack() as stack:
        url = args.url
        if url is None:
            from service_stack import api_stack, worker

            redis_url, url, _ = stack.enter_context(api_stack(["--http-parser", parser, "--loop", loop],
                                                                   redis_fsync=fsync))
            model = args.model
            if model is None:
                from wavediff.models.inference.pipeline import Pipeline

                model = str(Path(tempfile.mkdtemp()) / "tiny")
                Pipeline.random("tiny", seed=0).save(model)
            log = Path(tempfile.gettempdir()) / "bench_api_worker.log"
            extra = ["--threads", "1", *(["--formats", args.worker_formats] if args.worker_formats else [])]
            stack.enter_context(worker(redis_url, model, extra, log, nice=args.worker_nice,
                                       idle=args.worker_idle))
        reports = []
        for rate in rates:
            report = asyncio.run(run_load(url, rate, args.duration, args.post_share, warmup=args.warmup))
            report.update(http_parser=parser, loop=loop, worker_nice=args.worker_nice, worker_idle=args.worker_idle,
                          redis_fsync=fsync or "none", worker_formats=args.worker_formats or "glb (default)")
            print(f"API parser {parser}, loop {loop}, worker nice {args.worker_nice}"
                  f"{' SCHED_IDLE' if args.worker_idle else ''}, "
                  f"Redis appendfsync {fsync or 'none'}, worker formats {args.worker_formats or 'default'}:")
            _print(report)
            reports.append(report)
        met = [r["rate"] for r in reports if _meets(r)]
        if len(rates) > 1:
            print(f"highest rate that met every target: {max(met) if met else 'none'}")
        return reports


if __name__ == "__main__":
    main()
