"""Throughput of dynamic batching: N concurrent generate jobs through the real service (redis-server,
API subprocess, one worker subprocess), with ``--max-batch 8`` versus ``--max-batch 1``.

    .venv/bin/python benchmarks/bench_batching.py                # bundled model if present, else tiny
    .venv/bin/python benchmarks/bench_batching.py --jobs 8 --steps 20 --threads 2

Prints one line per configuration and the throughput ratio. Each configuration first runs one warm-up
job (model load and first-call costs are not counted), then times N jobs submitted at once.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
from pathlib import Path

from service_stack import api_stack, worker

from wavediff.client import AsyncClient


def pick_model(requested: str | None, tmp: Path) -> tuple[str | None, str]:
    """``(path or None, label)``: the requested checkpoint, the bundled one, or a tiny random one."""
    if requested:
        return requested, requested
    from wavediff.models.inference.pipeline import BUNDLED

    if (BUNDLED / "config.json").is_file():
        return None, f"bundled ({BUNDLED.name})"
    from wavediff.models.inference.pipeline import Pipeline

    path = tmp / "tiny"
    Pipeline.random("tiny", seed=0).save(path)
    return str(path), "tiny random (no bundled model)"


async def run_jobs(url: str, n: int, steps: int, seed0: int) -> float:
    async with AsyncClient(url, timeout=60) as c:
        t0 = time.perf_counter()
        jobs = await asyncio.gather(*(c.generate(seed=seed0 + i, steps=steps) for i in range(n)))
        infos = await asyncio.gather(*(j.wait(timeout=3600, poll_interval=0.1) for j in jobs))
        elapsed = time.perf_counter() - t0
    sizes = sorted({i.batch_size or 0 for i in infos})
    print(f"    batch sizes seen: {sizes}", flush=True)
    return elapsed


def measure(redis_url: str, api_url: str, model: str | None, max_batch: int, args: argparse.Namespace,
            log: Path) -> float:
    extra = ["--max-batch", str(max_batch), "--max-wait-ms", str(args.max_wait_ms), "--formats", "glb",
             "--log-level", "warning"]
    if args.threads:
        extra += ["--threads", str(args.threads)]
    with worker(redis_url, model, extra, log, args.device):
        asyncio.run(run_jobs(api_url, 1, args.steps, 10_000))  # warm-up
        elapsed = asyncio.run(run_jobs(api_url, args.jobs, args.steps, 1))
    print(f"  --max-batch {max_batch}: {args.jobs} jobs in {elapsed:.2f} s = {args.jobs / elapsed:.3f} jobs/s",
          flush=True)
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=8, help="concurrent generate jobs (one shape each)")
    ap.add_argument("--steps", type=int, default=8, help="denoising steps per job (sets the run time)")
    ap.add_argument("--max-batch", type=int, default=8)
    ap.add_argument("--max-wait-ms", type=int, default=100)
    ap.add_argument("--model", default=None, help="checkpoint folder (default: bundled, else tiny random)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads in the worker (0: torch default)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="wavediff-bench-") as tmp:
        model, label = pick_model(args.model, Path(tmp))
        log = Path(tmp) / "bench.log"
        with api_stack() as (redis_url, api_url, _):
            print(f"model: {label}; {args.jobs} concurrent jobs x {args.steps} steps, device {args.device}")
            batched = measure(redis_url, api_url, model, args.max_batch, args, log)
            single = measure(redis_url, api_url, model, 1, args, log)
    print(f"throughput ratio (max-batch {args.max_batch} vs 1): {single / batched:.2f}x")


if __name__ == "__main__":
    main()
