"""Do writes Redis has acknowledged survive ``kill -9`` of redis-server? Per appendfsync policy, under load.

    .venv/bin/python benchmarks/bench_redis_kill.py --rounds 8 --fsync everysec,always [--json OUT]

Each round starts a redis-server with an append-only file, keeps one client writing 1 MB values without
pause (the pressure that makes a background fsync slow, as the workers' GLB results do), and has another
client write small keys one by one, recording each acknowledged one; after 1–3 s it kills redis-server with
SIGKILL, restarts it on its file and counts the acknowledged keys that are missing. Redis documents that
with ``everysec`` a write may be postponed while a slow fsync runs, so a reply can come before its write;
``always`` writes and syncs before it replies. Also reports acknowledged writes per second, the cost of
each policy.
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import redis

from wavediff.server.embedded import RedisServer


def one_round(fsync: str, workdir: Path, seed: int) -> dict[str, Any]:
    server = RedisServer(workdir=workdir, appendonly=True, fsync=fsync).start()
    small, big = redis.Redis(port=server.port), redis.Redis(port=server.port)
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
    acked = 0
    t0 = time.monotonic()
    kill_at = t0 + random.Random(seed).uniform(1.0, 3.0)
    while time.monotonic() < kill_at:
        small.set(f"job{acked}", b"x" * 200)
        acked += 1
    seconds = time.monotonic() - t0
    assert server.proc is not None
    server.proc.kill()
    server.proc.wait()
    stop.set()
    thread.join()
    server.restart()
    check = redis.Redis(port=server.port)
    missing = sum(not check.exists(f"job{i}") for i in range(acked))
    server.stop()
    return {"fsync": fsync, "acked": acked, "missing": missing, "acked_per_s": acked / seconds}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--fsync", default="everysec,always")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="wavediff-redis-kill-") as tmp:
        for fsync in args.fsync.split(","):
            for r in range(args.rounds):
                rows.append(one_round(fsync, Path(tmp) / f"{fsync}{r}", seed=r))
                print(json.dumps(rows[-1]), flush=True)
    print("| appendfsync | rounds | acknowledged writes | missing after kill -9 | acknowledged per s (median) |")
    print("|---|---|---|---|---|")
    for fsync in args.fsync.split(","):
        mine = [r for r in rows if r["fsync"] == fsync]
        rates = sorted(r["acked_per_s"] for r in mine)
        print(f"| {fsync} | {len(mine)} | {sum(r['acked'] for r in mine)} | {sum(r['missing'] for r in mine)} | "
              f"{rates[len(rates) // 2]:.0f} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
