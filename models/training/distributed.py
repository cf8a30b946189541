"""Data-parallel training under ``torchrun``: which rank this process is, the process group, and the shares.

``torchrun`` (``python -m torch.distributed.run``) starts one process per rank and tells each its place
through the environment (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``/``MASTER_PORT``); the
same variables serve multi-node runs (``--nnodes``, ``--rdzv-endpoint``). Without them a process is the one
rank of a world of one and no process group is made, so single-process training runs exactly as before.

Backends: NCCL for CUDA devices, gloo for the CPU. A rank that dies is noticed by the others at their next
collective: gloo reports the closed connection at once, and the rank exits with :class:`PeerLost`'s
message (under torchrun on one machine the agent stops the other ranks first). The group's ``timeout``
bounds the wait for a peer that hangs or whose node is unreachable; NCCL's watchdog then ends the process
with its own message.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta

import numpy as np
import torch
import torch.distributed as dist


class PeerLost(RuntimeError):
    """Another rank stopped (killed, crashed, unreachable): this rank cannot go on and exits."""


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Rank 0 writes checkpoints, EMA, samples, logs and the progress bar; the others are silent."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1

    def share(self, n: int) -> np.ndarray:
        """This rank's positions in a global batch of ``n``: contiguous and disjoint, sizes differing by at
        most one (``np.array_split``), so that every position is read by exactly one rank."""
        return np.array_split(np.arange(n), self.size)[self.rank]


def world_from_env() -> World:
    """The rank ``torchrun`` gave this process, or the world of one."""
    env = os.environ
    return World(int(env.get("RANK", 0)), int(env.get("WORLD_SIZE", 1)), int(env.get("LOCAL_RANK", 0)))


def rank_device(device: str, world: World) -> str:
    """The device of this rank: ``cuda`` becomes ``cuda:LOCAL_RANK`` (one GPU per rank); a CPU run is shared."""
    kind = torch.device(device).type
    if not world.distributed or kind != "cuda":
        return device
    if torch.device(device).index is not None:
        raise ValueError(f"--device {device} names one GPU for {world.size} ranks; pass --device cuda and each "
                         "rank takes cuda:LOCAL_RANK")
    return f"cuda:{world.local_rank}"


@contextmanager
def process_group(world: World, device: str, timeout_s: float) -> Iterator[str]:
    """The process group of ``world`` for the length of the block (none for a world of one); yields this
    rank's device."""
    device = rank_device(device, world)
    if not world.distributed or dist.is_initialized():
        yield device
        return
    backend = "nccl" if torch.device(device).type == "cuda" else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(device)
    dist.init_process_group(backend, timeout=timedelta(seconds=timeout_s))
    try:
        yield device
    finally:
        dist.destroy_process_group()


def peer_lost(error: BaseException, world: World, step: int) -> PeerLost | None:
    """``error`` as a :class:`PeerLost` with a message that says what to do, when it came from the
    communication with another rank; None for any other error (a bug on this rank stays itself)."""
    text = str(error)
    if not isinstance(error, dist.DistError) and not any(w in text.lower() for w in ("gloo", "nccl")):
        return None
    first = text.strip().splitlines()[0] if text.strip() else ""
    return PeerLost(f"rank {world.rank} of {world.size}: another rank stopped answering at step {step} "
                    f"({type(error).__name__}: {first}); "
                    "this rank stops too. Continue from the last checkpoint with --resume, with any number "
                    "of ranks.")
