"""The API's CPU per request and its latencies under each HTTP stack, side by side: event loop (uvloop or
asyncio), HTTP parser (httptools or h11), Redis reply parser (hiredis or redis-py's Python one) and, as an
optional fourth field, Redis's appendfsync (always, everysec, none: no append-only file).

    .venv/bin/python benchmarks/bench_api_server_cpu.py [--rate 150] [--duration 10] [--rounds 3]
        [--variants uvloop/httptools/hiredis,asyncio/h11/python,uvloop/httptools/hiredis/none,...]
        [--worker] [--json OUT]

Each round starts, for each variant in turn, a private redis-server (append-only file, ``appendfsync
always`` unless the variant says otherwise, as embedded serve runs it) and ``wavediff serve`` against it,
and sends ``bench_api.run_load``'s open-loop mix (half ``POST /v1/generate``, half ``GET /v1/jobs/{id}``)
at ``--rate`` for ``--duration`` seconds after a 2 s warm-up. The API's CPU is read from
``/proc/<pid>/stat`` before and after and divided by the requests sent. Variants alternate within a
round, so a drift of the host's speed reaches them all. Redis's own latency monitor (threshold 5 ms)
reports its slowest event of each kind (``aof-fsync-always``, ``fork`` for an AOF rewrite, ``command``...)
in each run. Without ``--worker`` no job runs: the queue fills and most POSTs answer 429, as in ``bench_api.py``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import tempfile
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import redis
from bench_api import run_load
from bench_api_cpu import process_cpu_s
from service_stack import api_stack, worker

from wavediff.worker.protocol import decoded

WARMUP_S = 2.0
REDIS_LATENCY_MS = 5
# serve, with the API's Redis client made to parse replies in Python (redis-py's own parser) instead of
# hiredis; the rest of sys.argv is serve's command line.
PYTHON_PARSER_SERVE = """
import redis.asyncio as aioredis
from redis._parsers import _AsyncRESP3Parser
import typer
from wavediff.server.cli import serve_cmd
real = aioredis.Redis.from_url.__func__
aioredis.Redis.from_url = classmethod(lambda cls, url, **kw: real(cls, url, parser_class=_AsyncRESP3Parser, **kw))
typer.run(serve_cmd)
"""


def run_variant(variant: str, args: argparse.Namespace, model: str | None) -> dict[str, Any]:
    loop, parser, redis_parser, fsync = (variant.split("/") + ["always"])[:4]
    launcher = ("-c", PYTHON_PARSER_SERVE) if redis_parser == "python" else ("-m", "wavediff.server")
    with ExitStack() as stack:
        redis_url, url, pid = stack.enter_context(api_stack(["--loop", loop, "--http-parser", parser],
                                                            redis_fsync=None if fsync == "none" else fsync,
                                                            launcher=launcher))
        monitor = redis.Redis.from_url(redis_url)
        monitor.config_set("latency-monitor-threshold", REDIS_LATENCY_MS)
        if model is not None:
            log = Path(tempfile.gettempdir()) / "bench_api_server_cpu_worker.log"
            stack.enter_context(worker(redis_url, model, ["--threads", "1"], log, nice=19))
        before = process_cpu_s(pid)
        report = asyncio.run(run_load(url, args.rate, args.duration, 0.5, warmup=WARMUP_S))
        cpu_s = process_cpu_s(pid) - before
        redis_max_ms = {decoded(event) or "": int(worst) for event, _, _, worst in monitor.latency_latest()}
        monitor.close()
    sent = report["requests"] + int(args.rate * WARMUP_S)
    return {"variant": variant, "api_cpu_ms_per_request": round(cpu_s / sent * 1000, 3),
            "latency_ms": {route: r["latency_ms"] for route, r in report["routes"].items()},
            "achieved_rate": report["achieved_rate"], "redis_latency_max_ms": redis_max_ms}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=150.0)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--variants", default="asyncio/h11/python,uvloop/httptools/python,uvloop/httptools/hiredis",
                    help="comma-separated loop/parser/redis-parser triples; the first is the baseline")
    ap.add_argument("--worker", action="store_true", help="a worker of a tiny model runs the jobs (nice 19)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    variants = args.variants.split(",")
    model = None
    if args.worker:
        from wavediff.models.inference.pipeline import Pipeline

        model = str(Path(tempfile.mkdtemp()) / "tiny")
        Pipeline.random("tiny", seed=0).save(model)
    rows = []
    for r in range(args.rounds):
        for variant in variants:
            row = {"round": r, **run_variant(variant, args, model)}
            lat = row["latency_ms"]
            print(f"round {r} {variant:28s} API CPU {row['api_cpu_ms_per_request']:.3f} ms/request; p99 "
                  + ", ".join(f"{route} {v.get('p99', 0):.1f} ms" for route, v in lat.items())
                  + f"; Redis slowest (ms) {row['redis_latency_max_ms']}", flush=True)
            rows.append(row)
    means = {v: statistics.mean(r["api_cpu_ms_per_request"] for r in rows if r["variant"] == v) for v in variants}
    print("mean API CPU per request, and its ratio to the first variant:")
    for v, m in means.items():
        print(f"  {v:28s} {m:.3f} ms  x{m / means[variants[0]]:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"command": "python benchmarks/bench_api_server_cpu.py "
                                         f"--rate {args.rate:g} --duration {args.duration:g} --rounds {args.rounds}"
                                         + (" --worker" if args.worker else ""),
                                         "rows": rows, "mean_api_cpu_ms": means}, indent=1))


if __name__ == "__main__":
    main()
