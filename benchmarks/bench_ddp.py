"""Data-parallel training on this machine, side by side in one run: 1 process vs N ranks (torchrun).

    .venv/bin/python benchmarks/bench_ddp.py [--preset cpu] [--role generator] [--batch 8] [--ranks 2]
        [--warmup 2] [--iters 6] [--device cpu|cuda] [--data DIR] [--json OUT]

On the CPU (gloo) the ranks share the machine's cores; with ``--device cuda`` (NCCL) the process runs on
GPU 0 and each rank on its own GPU, so the same run gives steps per second on 1 and on N GPUs and the DDP
equality check on CUDA (``scripts/gpu_check.sh``).

Both sides run the trainer's own step (forward, backward, clipping, Adam, EMA) from the same seed on the same
global batches: the process with every core as threads, each rank with ``cores / ranks`` threads. Printed:
steps per second of each; the share of a rank's step spent in all-reduce, measured twice: the exposed cost
(the DDP step against the same step under ``no_sync``, where no gradient is sent) and the raw cost (one
all-reduce of every gradient, alone, as if nothing overlapped it); and the largest per-tensor relative
difference between the two sides' parameters after the synchronised steps.

Without ``--data`` it prepares 16 procedural chairs at the preset's resolution in a temporary folder.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import torch.distributed as dist

from wavediff.models.config import get_preset
from wavediff.models.data.prepare import prepare
from wavediff.models.training.distributed import process_group, world_from_env
from wavediff.models.training.trainer import TrainConfig, Trainer


def _config(args: argparse.Namespace, out: Path, threads: int, device: str = "cpu") -> TrainConfig:
    preset = get_preset(args.preset)
    return TrainConfig(role=args.role, data=str(args.data), out=str(out), preset=args.preset,
                       encoder=args.role == "generator" and preset.encoder is not None, batch_size=args.batch,
                       ckpt_every=10**9, threads=threads, precision=args.precision, device=device)


def _steps(trainer: Trainer, n: int, sync: bool = True) -> float:
    """Median seconds of ``n`` of the trainer's steps (the median, as other work on a shared machine lands on
    single steps); all ranks start together, and DDP's all-reduce keeps them in step."""
    if trainer.world.distributed:
        dist.barrier()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        with contextlib.ExitStack() as stack:
            if not sync:  # the same step with no gradient sent: what the step costs without communication
                for module in trainer.step_nets.values():
                    stack.enter_context(module.no_sync())  # type: ignore[operator]
            float(trainer.train_step(*trainer.share_of_batch(trainer.step)))
        trainer.step += 1
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _parameters(trainer: Trainer) -> dict[str, torch.Tensor]:
    return {f"{n}.{k}": v.detach().clone() for n, m in trainer.nets.items() for k, v in m.state_dict().items()}


def rank_main(args: argparse.Namespace) -> None:
    """One rank (under torchrun): timed synchronised steps, then the no_sync and raw all-reduce timings."""
    world = world_from_env()
    threads = max(1, (os.cpu_count() or 1) // world.size)
    with process_group(world, args.device, 600.0) as device:
        trainer = Trainer(_config(args, Path(args.result).parent / "ranks", threads, device), world=world)
        _steps(trainer, args.warmup)
        synced = _steps(trainer, args.iters)
        params = _parameters(trainer)
        unsynced = _steps(trainer, args.iters, sync=False)
        grads = torch.zeros(sum(p.numel() for m in trainer.nets.values() for p in m.parameters()), device=device)
        raw = 0.0  # a world of one (a node with one GPU) sends nothing
        if world.distributed:
            dist.all_reduce(grads)  # warm the connection
            dist.barrier()
            t0 = time.perf_counter()
            for _ in range(args.iters):
                dist.all_reduce(grads)
            raw = (time.perf_counter() - t0) / args.iters
            dist.barrier()
        if world.main:
            torch.save(params, Path(args.result).with_suffix(".pt"))
            Path(args.result).write_text(json.dumps({"s_per_step": synced, "s_per_step_no_sync": unsynced,
                                                     "allreduce_s": raw, "gradient_values": grads.numel(),
                                                     "threads_per_rank": threads}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--role", default="generator", choices=["generator", "detail"])
    ap.add_argument("--batch", type=int, default=8, help="The global batch (each rank takes its share).")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--iters", type=int, default=6)
    ap.add_argument("--precision", default="auto")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--data", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--result", help=argparse.SUPPRESS)  # set for the ranks by the driver
    args = ap.parse_args()
    if args.result:
        rank_main(args)
        return
    cores = os.cpu_count() or 1
    load_before = os.getloadavg()[0]  # other work on the machine slows the threaded process most
    with tempfile.TemporaryDirectory() as tmp:
        if args.data is None:
            preset = get_preset(args.preset)
            args.data = Path(tmp) / "data"
            prepare("synth:chair:16:0", args.data, resolution=preset.resolution, levels=preset.levels, workers=1)
        cuda = args.device == "cuda"
        single = Trainer(_config(args, Path(tmp) / "single", cores, "cuda:0" if cuda else "cpu"))
        _steps(single, args.warmup)
        one = _steps(single, args.iters)
        per_core = cores // args.ranks
        one_narrow = one
        if not cuda:  # a rank's threads in one process, for the scaling on shared cores
            narrow = Trainer(_config(args, Path(tmp) / "narrow", per_core))
            _steps(narrow, args.warmup)
            one_narrow = _steps(narrow, args.iters)
        torch.set_num_threads(cores)
        result = Path(tmp) / "ranks.json"
        forwarded = ["--preset", args.preset, "--role", args.role, "--batch", str(args.batch), "--warmup",
                     str(args.warmup), "--iters", str(args.iters), "--precision", args.precision,
                     "--device", args.device, "--data", str(args.data), "--result", str(result)]
        subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
                        str(args.ranks), __file__, *forwarded], check=True)
        ranks = json.loads(result.read_text())
        theirs = torch.load(result.with_suffix(".pt"), weights_only=True)
        ours = _parameters(single)
    diffs = {k: float((ours[k].double() - theirs[k].double()).norm() / ours[k].double().norm().clamp_min(1e-30))
             for k in ours}
    worst = max(diffs, key=diffs.__getitem__)
    n = args.ranks
    exposed = max(0.0, ranks["s_per_step"] - ranks["s_per_step_no_sync"])
    report = {
        "preset": args.preset, "role": args.role, "global_batch": args.batch, "ranks": n, "cores": cores,
        "iters": args.iters, "torch": torch.__version__,
        "precision": "fp64" if single.dtype == torch.float64 else "bf16" if single.bf16 else "fp32",
        "one_process": {"threads": cores, "s_per_step": one, "steps_per_s": 1 / one},
        "one_process_rank_threads": {"threads": per_core, "s_per_step": one_narrow, "steps_per_s": 1 / one_narrow},
        "ranks_gloo": {"threads_per_rank": ranks["threads_per_rank"], "s_per_step": ranks["s_per_step"],
                       "steps_per_s": 1 / ranks["s_per_step"], "s_per_step_no_sync": ranks["s_per_step_no_sync"],
                       "allreduce_s": ranks["allreduce_s"], "gradient_values": ranks["gradient_values"]},
        "speedup": one / ranks["s_per_step"],
        "allreduce_share_exposed": exposed / ranks["s_per_step"],
        "allreduce_share_raw": ranks["allreduce_s"] / ranks["s_per_step"],
        "max_relative_parameter_difference": diffs[worst], "worst_tensor": worst,
        "load_average_1min": [load_before, os.getloadavg()[0]],
    }
    r = report
    print(f"\n{args.preset} {args.role}, global batch {args.batch}, {cores} cores, {r['precision']}, "
          f"{args.iters} timed steps after {args.warmup}, load average {load_before:.1f} → {os.getloadavg()[0]:.1f}")
    print(f"{'':28s} {'1 process':>12s} {'1 process':>12s} {f'{n} gloo ranks':>14s}")
    print(f"{'threads':28s} {cores:12d} {per_core:12d} {ranks['threads_per_rank']:>9d} each")
    print(f"{'steps / s':28s} {1 / one:12.3f} {1 / one_narrow:12.3f} {1 / ranks['s_per_step']:14.3f}   "
          f"({r['speedup']:.2f}x the first)")
    print(f"{'s / step (median)':28s} {one:12.3f} {one_narrow:12.3f} {ranks['s_per_step']:14.3f}")
    print(f"{'s / step without all-reduce':28s} {'':12s} {'':12s} {ranks['s_per_step_no_sync']:14.3f}")
    print(f"all-reduce share of a rank's step: {r['allreduce_share_exposed']:.1%} exposed (DDP − no_sync), "
          f"{r['allreduce_share_raw']:.1%} raw ({ranks['gradient_values'] / 1e6:.2f} M fp32 values alone, "
          f"{ranks['allreduce_s'] * 1e3:.1f} ms)")
    print(f"parameter difference after {args.warmup + args.iters} steps: {diffs[worst]:.2e} relative, worst "
          f"tensor {worst}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
