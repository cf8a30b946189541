#!/usr/bin/env python3
"""Resident memory of an embedded ``wavediff serve``: the API, Redis, each worker and its upload sandbox.

Starts ``wavediff serve`` on a free port with the given models, waits until ``/readyz`` says every model
has a ready worker, then reads every process of its tree from ``/proc``: RSS (what ``top`` shows; shared
library pages count in every process) and PSS (shared pages split between the processes that map them,
so the PSS of a tree adds up to what it costs the machine). Run it once per worker layout to compare::

    benchmarks/bench_serve_memory.py --models chair,table,airplane,cabinet,lamp
    benchmarks/bench_serve_memory.py --models chair,table,airplane,cabinet,lamp --shared-worker
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from wavediff.server.embedded import free_port


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out += [int(c) for c in text]
    return out


def _tree(pid: int) -> list[int]:
    pids, todo = [], [pid]
    while todo:
        p = todo.pop()
        pids.append(p)
        with contextlib.suppress(FileNotFoundError):
            todo += _children(p)
    return pids


def _kb(path: str, key: str) -> int:
    for line in Path(path).read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    return 0


def _role(cmd: str) -> str:
    if "redis-server" in cmd:
        return "redis"
    if "sandbox" in cmd or "multiprocessing" in cmd or "spawn_main" in cmd:
        return "upload sandbox"
    if "wavediff.worker" in cmd or " worker" in cmd:
        return "worker"
    return "api"


def measure(pid: int) -> list[dict]:
    rows = []
    for p in _tree(pid):
        try:
            cmd = Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
            rows.append({"pid": p, "role": _role(cmd), "rss_mb": _kb(f"/proc/{p}/status", "VmRSS") / 1024,
                         "pss_mb": _kb(f"/proc/{p}/smaps_rollup", "Pss") / 1024, "cmd": cmd[:160]})
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return rows


def _ready(port: int, models: list[str]) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/v1/models", timeout=5) as resp:
            listed = json.load(resp)
    except OSError:
        return False
    return set(models) <= {m["name"] for m in listed["models"] if m["workers"] > 0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="chair,table", help="bundled model names, comma-separated")
    ap.add_argument("--shared-worker", action="store_true", help="one worker process serves every model")
    ap.add_argument("--settle", type=float, default=20.0, help="seconds to wait after ready (lazy imports)")
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--json", help="write the rows and totals here")
    args = ap.parse_args()
    models = [m for m in args.models.split(",") if m]
    port = free_port()
    wavediff = str(Path(sys.executable).with_name("wavediff"))
    cmd = [wavediff, "serve", "--port", str(port), *[a for m in models for a in ("--model", m)],
           "--shared-worker" if args.shared_worker else "--worker-per-model"]  # serve's default is shared
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.monotonic()
    try:
        while not _ready(port, models):
            if proc.poll() is not None or time.monotonic() - t0 > args.timeout:
                raise SystemExit(f"serve did not become ready (exit {proc.poll()})")
            time.sleep(1.0)
        ready_s = time.monotonic() - t0
        time.sleep(args.settle)
        rows = measure(proc.pid)
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=120)
    totals: dict[str, dict[str, float]] = {}
    for r in rows:
        t = totals.setdefault(r["role"], {"processes": 0, "rss_mb": 0.0, "pss_mb": 0.0})
        t["processes"] += 1
        t["rss_mb"] += r["rss_mb"]
        t["pss_mb"] += r["pss_mb"]
    layout = "shared worker" if args.shared_worker else "one worker per model"
    print(f"{len(models)} models ({', '.join(models)}), {layout}; ready in {ready_s:.0f} s")
    for role, t in sorted(totals.items()):
        print(f"  {role:>15}: {t['processes']:2d} processes, RSS {t['rss_mb']:7.0f} MB, PSS {t['pss_mb']:7.0f} MB")
    rss, pss = sum(r["rss_mb"] for r in rows), sum(r["pss_mb"] for r in rows)
    print(f"  {'total':>15}: {len(rows):2d} processes, RSS {rss:7.0f} MB, PSS {pss:7.0f} MB")
    if args.json:
        Path(args.json).write_text(json.dumps({"models": models, "layout": layout, "ready_s": ready_s,
                                               "rows": rows, "totals": totals, "rss_mb": rss, "pss_mb": pss},
                                              indent=1))


if __name__ == "__main__":
    main()
