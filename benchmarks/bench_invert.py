"""Invert jobs end to end through the real service, at the API's defaults, in each precision side by side.

    .venv/bin/python benchmarks/bench_invert.py [--model PATH] [--meshes 'kenney_chair*.glb'] [--limit 10]
        [--precisions fp32,bf16] [--inversion-iters default,0,2@50] [--mesh-upsample default,1]

A private redis-server, the API and one worker process per precision; each mesh of ``../shared/meshes/
furniture`` matching the glob is uploaded with no options (the defaults users get), and the seconds from
upload to the finished job (TSDF → code → x_T → sampling → detail → mesh → GLB, plus queueing and
polling) are reported with the job's own Chamfer distance to its input. ``--inversion-iters`` runs each
precision once per value of the job's ``inversion_iters`` (``default``: unset, the service's default;
``k@s`` also sets the job's ``steps`` to s), and once per value of its ``mesh_upsample`` (``default``: unset,
the model's ``invert_mesh_upsample``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from service_stack import api_stack, worker

from wavediff.client import Client

REPO = Path(__file__).resolve().parents[1]
FURNITURE = REPO.parent / "shared" / "meshes" / "furniture"


def run_precision(redis_url: str, api_url: str, model: str | None, precision: str, meshes: list[Path],
                  log: Path, iters: list[str], upsamples: list[str]) -> dict[str, dict]:
    """One worker in ``precision``; every mesh inverted once per ``iters`` × ``upsamples`` setting
    (alternating, so drift hits them alike), keyed ``precision`` (both unset) or
    ``precision[/iters=k[@s]][/upsample=u]``."""
    keys = {(k, u): precision + ("" if k == "default" else f"/iters={k}") + ("" if u == "default" else f"/upsample={u}")
            for k in iters for u in upsamples}
    rows: dict[str, list[dict]] = {key: [] for key in keys.values()}
    with worker(redis_url, model, ["--precision", precision, "--formats", "glb", "--log-level", "warning"], log), \
            Client(api_url, timeout=60) as c:
        c.invert(meshes[0]).wait(timeout=600, progress=False)  # warm-up
        for path in meshes:
            for (k, u), key in keys.items():
                t0 = time.perf_counter()
                count, _, steps = k.partition("@")
                info = c.invert(path, inversion_iters=None if count == "default" else int(count),
                                steps=int(steps) if steps else None,
                                mesh_upsample=None if u == "default" else int(u)).wait(
                                    timeout=600, progress=False, poll_interval=0.05)
                rows[key].append({"mesh": path.name, "seconds": time.perf_counter() - t0,
                                  "chamfer_x1e3": 1e3 * float(info.results[0].chamfer or 0.0)})
                print(f"  {key} {path.name}: {rows[key][-1]['seconds']:.2f} s, "
                      f"CD×10³ {rows[key][-1]['chamfer_x1e3']:.2f}", flush=True)
    out = {key: summary(r) for key, r in rows.items()}
    return out


def summary(rows: list[dict]) -> dict:
    seconds = [r["seconds"] for r in rows]
    return {"median_s": statistics.median(seconds), "mean_s": statistics.mean(seconds), "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="NAME or PATH (default: the bundled chair)")
    ap.add_argument("--meshes", default="kenney_chair*.glb")
    ap.add_argument("--limit", type=int, default=10)
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--inversion-iters", default="default",
                    help="Comma-separated inversion_iters per job, each optionally '@steps'; 'default': unset.")
    ap.add_argument("--mesh-upsample", default="default",
                    help="Comma-separated mesh_upsample per job; 'default': unset (the model's).")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    iters, upsamples = args.inversion_iters.split(","), args.mesh_upsample.split(",")
    meshes = sorted(FURNITURE.glob(args.meshes))[: args.limit]
    if not meshes:
        raise SystemExit(f"no meshes match {args.meshes!r} in {FURNITURE}")
    with tempfile.TemporaryDirectory(prefix="wavediff-bench-") as tmp, api_stack() as (redis_url, api_url, _):
        report: dict = {}
        for p in args.precisions.split(","):
            report.update(run_precision(redis_url, api_url, args.model, p, meshes, Path(tmp) / "bench.log", iters,
                                        upsamples))
    if "fp32" in report and "bf16" in report:
        report["ratio_fp32_over_bf16_median"] = report["fp32"]["median_s"] / report["bf16"]["median_s"]
    print(json.dumps({k: (v if not isinstance(v, dict) else {kk: vv for kk, vv in v.items() if kk != "rows"})
                      for k, v in report.items()}, indent=1))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
