"""Chaos soak: mixed jobs for a bounded time while workers are killed (SIGKILL) and restarted at random
and Redis is killed once and restarted on its append-only file. Every accepted job must end: counted as
succeeded, failed with a reason (by error_type), lost (its id unknown) or stuck (not final at the end).

    python benchmarks/chaos_soak.py --minutes 25                       # the documented run
    python benchmarks/chaos_soak.py --minutes 5 --workers 2 --json out.json

Own private redis-server (appendonly), API and workers of a tiny random model; nothing shared.
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import random
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx

from wavediff.server.embedded import RedisServer, free_port, ready_workers, worker_command

TET = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
# 512 points on a unit sphere as .xyz text, for the reconstruct jobs of the mix
CLOUD = "".join(f"{x:.5f} {y:.5f} {z:.5f}\n" for x, y, z in (
    (math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a))
    for a, b in ((math.acos(1 - 2 * (k + 0.5) / 512), math.pi * (1 + 5 ** 0.5) * k) for k in range(512)))).encode()
FINAL = {"succeeded", "failed", "canceled"}
STALL_S = 120.0  # no job finished for this long while some are not final: those are stuck


def _job(rng: random.Random) -> tuple[str, dict[str, Any]]:
    """One request of the mix: generate, invert and reconstruct (multipart), interpolate, part_replace,
    part_regenerate."""
    kind = rng.choice(["generate", "generate", "invert", "reconstruct", "interpolate", "part_replace",
                       "part_regenerate"])
    seed = rng.randrange(10**6)
    region = [{"min": [-1, -1, -1], "max": [0, 1, 1]}]
    bodies: dict[str, dict[str, Any]] = {
        "generate": {"n": rng.randint(1, 4), "steps": 2, "seed": seed},
        "invert": {"steps": "2", "refine_steps": "0", "seed": str(seed)},
        "reconstruct": {"steps": "2", "seed": str(seed)},
        "interpolate": {"a": {"seed": seed}, "b": {"mesh": base64.b64encode(TET).decode()}, "alphas": [0.5],
                        "steps": 2},
        "part_replace": {"a": {"seed": seed}, "b": {"seed": seed + 1}, "region": region, "steps": 20, "delta_t": 10},
        "part_regenerate": {"a": {"seed": seed}, "region": region, "steps": 20, "delta_t": 10},
    }
    return kind, bodies[kind]


def _submit(http: httpx.Client, kind: str, body: dict[str, Any]) -> httpx.Response:
    if kind == "invert":
        return http.post("/v1/invert", files={"file": ("t.obj", TET)}, data=body)
    if kind == "reconstruct":
        return http.post("/v1/reconstruct", files={"file": ("sphere.xyz", CLOUD)}, data=body)
    return http.post(f"/v1/{kind.replace('_', '-')}", json=body)


class Fleet:
    def __init__(self, redis_url: str, model: str, log_dir: Path, n: int) -> None:
        self.redis_url, self.model, self.log_dir = redis_url, model, log_dir
        self.procs: list[subprocess.Popen[bytes]] = [self._spawn() for _ in range(n)]

    def _spawn(self) -> subprocess.Popen[bytes]:
        log = (self.log_dir / f"worker-{time.monotonic_ns()}.log").open("wb")
        args = ["--threads", "1", "--heartbeat-ms", "500", "--reclaim-idle-ms", "3000", "--max-deliveries", "5"]
        return subprocess.Popen(worker_command(self.redis_url, self.model, extra=args), stdout=log,
                                stderr=subprocess.STDOUT, cwd=tempfile.gettempdir())

    def kill_random(self, rng: random.Random) -> None:
        victim = rng.choice(self.procs)
        victim.kill()
        victim.wait()
        self.procs[self.procs.index(victim)] = self._spawn()

    def stop(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.wait(timeout=60)


def soak(minutes: float, n_workers: int, rate: float, kill_every: float, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    work = Path(tempfile.mkdtemp(prefix="wavediff-chaos-"))
    from wavediff.models.inference.pipeline import Pipeline

    model = work / "tiny"
    Pipeline.random("tiny", seed=0).save(model)
    redis = RedisServer(workdir=work / "redis", appendonly=True).start()
    port = free_port()
    api = subprocess.Popen([sys.executable, "-m", "wavediff.server", "--redis-url", redis.url, "--port", str(port),
                            "--log-level", "warning"], stdout=(work / "api.log").open("wb"),
                           stderr=subprocess.STDOUT, cwd=tempfile.gettempdir())
    fleet = Fleet(redis.url, str(model), work, n_workers)
    url = f"http://127.0.0.1:{port}"
    accepted: dict[str, str] = {}
    accepted_at: dict[str, float] = {}  # seconds after the start, to place a lost or stuck job among the events
    refused: Counter[str] = Counter()
    events: list[str] = []
    try:
        deadline = time.monotonic() + 600
        while ready_workers(redis.url) < n_workers:
            if time.monotonic() > deadline:
                raise SystemExit(f"workers did not start; logs in {work}")
            time.sleep(0.2)
        t0 = time.monotonic()
        end = t0 + minutes * 60
        next_kill = t0 + kill_every
        redis_restart_at = t0 + minutes * 30  # once, half way
        with httpx.Client(base_url=url, timeout=10) as http:
            i = 0
            while time.monotonic() < end:
                kind, body = _job(rng)
                try:
                    resp = _submit(http, kind, body)
                    if resp.status_code == 202:
                        accepted[resp.json()["job_id"]] = kind
                        accepted_at[resp.json()["job_id"]] = round(time.monotonic() - t0, 2)
                    else:
                        refused[f"{resp.status_code} {resp.json().get('error_type')}"] += 1
                except httpx.HTTPError as exc:
                    refused[type(exc).__name__] += 1
                now = time.monotonic()
                if now >= next_kill:
                    fleet.kill_random(rng)
                    events.append(f"{now - t0:7.1f}s kill -9 a worker")
                    next_kill = now + rng.uniform(0.5, 1.5) * kill_every
                if redis_restart_at and now >= redis_restart_at:
                    assert redis.proc is not None
                    redis.proc.kill()
                    redis.proc.wait()
                    time.sleep(1.0)
                    redis.restart()
                    events.append(f"{now - t0:7.1f}s kill -9 redis-server, restarted on its append-only file")
                    redis_restart_at = 0
                i += 1
                time.sleep(max(0.0, t0 + i / rate - time.monotonic()))
            submitted_s = time.monotonic() - t0
            outcome: dict[str, dict[str, Any] | None] = {}
            # let the backlog drain with the workers left alone; a job is stuck once nothing has finished
            # for STALL_S while it is still not final
            pending = set(accepted)
            last_seen: dict[str, str] = {}  # the last non-final status of each pending job
            last_progress = time.monotonic()
            while pending and time.monotonic() - last_progress < STALL_S:
                for job_id in list(pending):
                    try:
                        r = http.get(f"/v1/jobs/{job_id}")
                    except httpx.HTTPError:
                        continue
                    if r.status_code == 404:
                        outcome[job_id] = None
                        pending.discard(job_id)
                        last_progress = time.monotonic()
                    elif r.status_code == 200 and r.json()["status"] in FINAL:
                        outcome[job_id] = r.json()
                        pending.discard(job_id)
                        last_progress = time.monotonic()
                    elif r.status_code == 200:
                        last_seen[job_id] = r.json()["status"]
                time.sleep(1.0)
            drain_s = time.monotonic() - t0 - submitted_s
    finally:
        fleet.stop()
        api.terminate()
        api.wait(timeout=30)
        redis.stop()
    statuses = Counter(o["status"] if o else "lost" for o in outcome.values())
    reasons = Counter(o["error"]["error_type"] for o in outcome.values() if o and o["status"] == "failed")
    return {"minutes": minutes, "workers": n_workers, "rate_per_s": rate, "kill_every_s": kill_every, "seed": seed,
            "submitting_s": round(submitted_s, 1), "draining_s": round(drain_s, 1),
            "worker_kills": sum("worker" in e for e in events),
            "redis_restarts": sum("redis" in e for e in events), "accepted": len(accepted),
            "refused": dict(refused), "by_type": dict(Counter(accepted.values())),
            "succeeded": statuses["succeeded"], "failed": statuses["failed"], "failed_reasons": dict(reasons),
            "canceled": statuses["canceled"], "lost": statuses["lost"], "stuck": len(pending),
            "lost_jobs": [{"id": j, "type": accepted[j], "accepted_at_s": accepted_at[j]}
                          for j, o in outcome.items() if o is None],
            "stuck_jobs": [{"id": j, "type": accepted[j], "accepted_at_s": accepted_at[j],
                            "status": last_seen.get(j)} for j in sorted(pending)], "events": events,
            "logs": str(work)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=25.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rate", type=float, default=2.0, help="job submissions per second")
    ap.add_argument("--kill-every", type=float, default=20.0, help="mean seconds between worker kills")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    report = soak(args.minutes, args.workers, args.rate, args.kill_every, args.seed)
    print(json.dumps({k: v for k, v in report.items() if k != "events"}, indent=1))
    print("\n".join(report["events"]))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    if report["lost"] or report["stuck"]:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
