"""Run a per-pair distance over many shape pairs: in process or in a spawn pool, with a tqdm ETA.

Why a pool of processes: the exact EMD solver and the KD-tree queries are single-threaded C code, so
the only way to use more than one core is more processes. ``spawn`` (not ``fork``) because torch and
BLAS thread pools do not survive a fork reliably; each worker receives the point sets once (initializer)
and then only small blocks of pair indices.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence

import numpy as np

Clouds = np.ndarray | Sequence[np.ndarray]
PairFn = Callable[["PairKernel", int, int], float]

_WORKER: PairKernel | None = None


class PairKernel:
    """The two point sets plus per-shape caches (KD-trees), evaluated on blocks of (i, j) pairs."""

    def __init__(self, a: Clouds, b: Clouds, fn: PairFn) -> None:
        self.a, self.b, self.fn = a, b, fn
        self.symmetric = b is a
        self.cache_a: dict[int, object] = {}
        self.cache_b: dict[int, object] = self.cache_a if self.symmetric else {}

    def __call__(self, block: np.ndarray) -> np.ndarray:
        return np.array([self.fn(self, int(i), int(j)) for i, j in block], dtype=np.float64)


def _init_worker(a: Clouds, b: Clouds | None, fn: PairFn) -> None:
    global _WORKER
    # Workers hand POT only numpy arrays: skip its torch backend, which costs seconds per worker import.
    os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")
    _WORKER = PairKernel(a, a if b is None else b, fn)


def _work(task: tuple[int, np.ndarray]) -> tuple[int, np.ndarray]:
    assert _WORKER is not None, "worker used before its initializer ran"
    k, block = task
    return k, _WORKER(block)


def pair_indices(n_a: int, n_b: int | None) -> np.ndarray:
    """(P, 2) pairs: every (i, j) of an n_a × n_b matrix, or only i < j when ``n_b`` is None (symmetric)."""
    if n_b is None:
        i, j = np.triu_indices(n_a, k=1)
    else:
        i, j = (g.ravel() for g in np.indices((n_a, n_b)))
    return np.stack([i, j], axis=1).astype(np.int64)


def fill_matrix(values: np.ndarray, pairs: np.ndarray, n_a: int, n_b: int | None) -> np.ndarray:
    """Scatter per-pair values into the (n_a, n_b) matrix; the symmetric case is mirrored, diagonal 0."""
    out = np.zeros((n_a, n_a if n_b is None else n_b), dtype=np.float64)
    out[pairs[:, 0], pairs[:, 1]] = values
    if n_b is None:
        out[pairs[:, 1], pairs[:, 0]] = values
    return out


def evaluate_pairs(a: Clouds, b: Clouds | None, fn: PairFn, pairs: np.ndarray, *, workers: int = 1,
                   block: int = 32, progress: bool = False, desc: str = "pairs") -> np.ndarray:
    """``fn`` on each (i, j) row of ``pairs`` (``b`` None: both index ``a``), in order; same result for any
    ``workers``. ``progress`` shows a tqdm bar on stderr whose ETA is remaining pairs at the running rate."""
    from tqdm import tqdm

    values = np.empty(len(pairs), dtype=np.float64)
    blocks = [pairs[s: s + block] for s in range(0, len(pairs), block)]
    workers = max(1, min(int(workers), len(blocks)))
    with tqdm(total=len(pairs), desc=desc, unit="pair", disable=not progress, smoothing=0.05,
              dynamic_ncols=True) as bar:
        if workers == 1:
            kernel = PairKernel(a, a if b is None else b, fn)
            for k, blk in enumerate(blocks):
                values[k * block: k * block + len(blk)] = kernel(blk)
                bar.update(len(blk))
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(workers, initializer=_init_worker, initargs=(a, b, fn)) as pool:
                for k, vals in pool.imap_unordered(_work, enumerate(blocks)):
                    values[k * block: k * block + len(vals)] = vals
                    bar.update(len(vals))
    return values


def run_pairs(a: Clouds, b: Clouds | None, fn: PairFn, *, workers: int = 1, block: int = 32,
              progress: bool = False, desc: str = "pairs") -> np.ndarray:
    """The full ``a`` × ``b`` matrix of ``fn`` (``b`` None: a × a, from the upper triangle only)."""
    n_b = None if b is None else len(b)
    pairs = pair_indices(len(a), n_b)
    values = evaluate_pairs(a, b, fn, pairs, workers=workers, block=block, progress=progress, desc=desc)
    return fill_matrix(values, pairs, len(a), n_b)


def run_paired(a: Clouds, b: Clouds, fn: PairFn, *, workers: int = 1, progress: bool = False,
               desc: str = "pairs") -> np.ndarray:
    """``fn(a[k], b[k])`` for every k: the diagonal only, e.g. inputs against their reconstructions."""
    pairs = np.repeat(np.arange(len(a), dtype=np.int64)[:, None], 2, axis=1)
    return evaluate_pairs(a, b, fn, pairs, workers=workers, block=1, progress=progress, desc=desc)
