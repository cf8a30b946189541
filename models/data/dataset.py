"""Streaming reader of a coefficient dataset: a folder made by ``wavediff prepare`` (see models.prepare for
the layout), or the authors' arrays (one ``{cat}_{clip}_{wavelet}_{level}_{pad}[_testing].npy`` per level, as
their ``data/convert_wavelet.py`` writes them), read in place without preparing meshes again."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

AUTHORS_ARRAY = re.compile(r"(?P<cat>.+?)_(?P<clip>[0-9.]+)_(?P<wavelet>[a-z]+[0-9.]*)_(?P<level>\d+)_(?P<pad>[a-z]+)"
                           r"(?P<testing>_testing)?\.npy")


def authors_arrays(root: Path) -> tuple[Path, Path, dict] | None:
    """(coarse file, detail file, config) of the authors' arrays at ``root`` (a folder holding one category's
    training pair, or the coarse file itself, e.g. ``03001627_0.1_bior6.8_3_zero_testing.npy``), or None."""
    from wavediff.models.representation.wavelet import pyramid_sizes

    if root.is_file():
        coarse = root
    else:
        coarse_files = sorted({p for p in root.glob("*.npy") if (m := AUTHORS_ARRAY.fullmatch(p.name))
                               and not m["testing"] and int(m["level"]) >= 2
                               and (p.with_name(p.name.replace(f"_{m['level']}_", f"_{int(m['level']) - 1}_", 1))
                                    .exists())}, key=lambda p: -int(AUTHORS_ARRAY.fullmatch(p.name)["level"]))
        if not coarse_files:
            return None
        cats = {AUTHORS_ARRAY.fullmatch(p.name)["cat"] for p in coarse_files}
        if len(cats) > 1:
            raise ValueError(f"{root} holds the arrays of several categories ({', '.join(sorted(cats))}); "
                             "name one category's coarse file")
        coarse = coarse_files[0]
    m = AUTHORS_ARRAY.fullmatch(coarse.name)
    if m is None:
        return None
    level = int(m["level"])
    detail = coarse.with_name(coarse.name.replace(f"_{level}_", f"_{level - 1}_", 1))
    if not detail.exists():
        raise FileNotFoundError(f"{coarse.name} has no detail array beside it ({detail.name})")
    c_size, d_size = (np.load(f, mmap_mode="r").shape[-1] for f in (coarse, detail))
    fits = [n for n in range(16, 1025) if pyramid_sizes(n, level, m["wavelet"])[-2:] == [d_size, c_size]]
    if not fits:
        raise ValueError(f"{coarse.name}: no grid has a {c_size}³ level-{level} and {d_size}³ level-{level - 1} "
                         f"{m['wavelet']} pyramid")
    resolution = next((n for n in fits if n % 2**level == 0), fits[-1])  # 256 (not 255) for 46³ and 76³
    config = {"resolution": resolution, "levels": level, "wavelet": m["wavelet"], "clip": float(m["clip"]),
              "coarse_size": c_size, "detail_size": d_size}
    return coarse, detail, config


class CoefficientDataset:
    """Index over the chunks; arrays are memory-mapped, so RAM holds only what a batch touches."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.chunks: list[tuple[np.ndarray, np.ndarray]] = []
        self.ids: list[str] = []
        self.index: list[tuple[int, int]] = []
        cfg = self.root / "dataset.json"
        if not cfg.exists():
            found = authors_arrays(self.root) if self.root.exists() else None
            if found is None:
                raise FileNotFoundError(f"{self.root} is not a prepared dataset (no dataset.json) nor the "
                                        "authors' coefficient arrays")
            self._read_authors(*found)
            return
        self.config = json.loads(cfg.read_text())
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

    def _read_authors(self, coarse_file: Path, detail_file: Path, config: dict) -> None:
        """One chunk: the two arrays, memory-mapped (the authors' loader reads both into RAM: 11.6 GB for
        the chairs). They save no ids, so shape k is ``{cat}_{k:05d}`` in their array order."""
        coarse, detail = np.load(coarse_file, mmap_mode="r"), np.load(detail_file, mmap_mode="r")
        if len(coarse) != len(detail):
            raise ValueError(f"{coarse_file.name} holds {len(coarse)} shapes and {detail_file.name} {len(detail)}")
        self.config = config
        self.chunks.append((coarse, detail))
        cat = AUTHORS_ARRAY.fullmatch(coarse_file.name)["cat"]  # type: ignore[index]
        self.ids = [f"{cat}_{k:05d}" for k in range(len(coarse))]
        self.index = [(0, k) for k in range(len(coarse))]
        if not self.index:
            raise ValueError(f"{coarse_file} holds no shapes")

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
