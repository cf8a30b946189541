"""Which arithmetic is fast here: the one check that serving (``Pipeline``) and training share."""

from __future__ import annotations

from pathlib import Path

import torch

# fp32, or bfloat16 autocast around the network forwards (AMX / AVX-512 BF16 CPUs, CUDA), or float16 autocast
# (CUDA only: CPUs have no fast float16 convolutions); the samplers' algebra, the wavelet transform and meshing
# stay fp32. Drift and speed: benchmarks/bench_precision.py,
# benchmarks/bench_nwd_speed.py; training: benchmarks/bench_train_speed.py.
PRECISIONS = ("fp32", "bf16", "fp16")


def bf16_supported(device: str) -> bool:
    """Whether bfloat16 is fast here: a CUDA device that has it, or a CPU with AMX or AVX-512 BF16."""
    kind = torch.device(device).type
    if kind == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    cpuinfo = Path("/proc/cpuinfo")
    flags = set(cpuinfo.read_text().split()) if kind == "cpu" and cpuinfo.is_file() else set()
    return bool(flags & {"amx_bf16", "avx512_bf16"})


def resolve_precision(precision: str, device: str, auto: str = "bf16") -> str:
    """``precision`` checked; ``"auto"`` becomes ``auto`` where bf16 is fast on ``device``, else fp32 (a model
    passes its measured default, training bf16)."""
    if precision == "auto":
        return auto if bf16_supported(device) else "fp32"
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be auto or one of {PRECISIONS}")
    if precision == "fp16" and torch.device(device).type != "cuda":
        raise ValueError(f"precision fp16 runs on CUDA only, not on {device}: use bf16 or fp32")
    return precision
