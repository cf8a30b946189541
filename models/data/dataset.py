"""Streaming reader of a prepared coefficient dataset (see models.prepare for the layout)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch


class CoefficientDataset:
    """Index over the chunks; arrays are memory-mapped, so RAM holds only what a batch touches."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        cfg = self.root / "dataset.json"
        if not cfg.exists():
            raise FileNotFoundError(f"{self.root} is not a prepared dataset (no dataset.json)")
        self.config = json.loads(cfg.read_text())
        self.chunks: list[tuple[np.ndarray, np.ndarray]] = []
        self.ids: list[str] = []
        self.index: list[tuple[int, int]] = []
        for meta_path in sorted(self.root.glob("chunk_*.json")):
            meta = json.loads(meta_path.read_text())
            if not meta["shapes"]:
                continue
            stem = meta_path.name[: -len(".json")]
            coarse = np.load(self.root / f"{stem}.coarse.npy", mmap_mode="r")
            detail = np.load(self.root / f"{stem}.detail.npy", mmap_mode="r")
            ci = len(self.chunks)
            self.chunks.append((coarse, detail))
            for k, shape in enumerate(meta["shapes"]):
                self.ids.append(shape["id"])
                self.index.append((ci, k))
        if not self.index:
            raise ValueError(f"{self.root} holds no shapes")

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        ci, k = self.index[i]
        coarse, detail = self.chunks[ci]
        return np.asarray(coarse[k]), np.asarray(detail[k])

    def batch_indices(self, batch_size: int, seed: int, step: int) -> np.ndarray:
        """The sorted shape indices of batch ``step`` (see :meth:`batches`): a function of the step alone, so
        that data-parallel ranks can each read their own share of the same global batch."""
        n = len(self)
        epoch, pos = divmod(step, max(1, n // batch_size))
        perm = np.random.default_rng([seed, epoch]).permutation(n)
        return np.sort(perm[pos * batch_size:(pos + 1) * batch_size])

    def batches(self, batch_size: int, seed: int, start_step: int = 0, with_detail: bool = True
                ) -> Iterator[tuple[torch.Tensor, torch.Tensor | None]]:
        """Endless shuffled batches; epoch e uses permutation seed (seed, e), so resuming at
        ``start_step`` replays exactly the batches a run without interruption would have seen."""
        step = start_step
        while True:
            items = [self[int(i)] for i in self.batch_indices(batch_size, seed, step)]
            c = torch.from_numpy(np.stack([it[0] for it in items]))[:, None]
            d = torch.from_numpy(np.stack([it[1] for it in items]))[:, None] if with_detail else None
            yield c, d
            step += 1
