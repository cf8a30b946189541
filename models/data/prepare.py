"""Mesh folder or procedural family → chunked coarse/detail coefficient dataset.

Layout of OUT:
- ``dataset.json``: representation config (resolution, levels, wavelet, clip, sizes).
- ``chunk_XXXXX.coarse.npy`` (k, C, C, C) and ``chunk_XXXXX.detail.npy`` (k, D, D, D), float32,
  memory-mappable so training streams them without loading the set into RAM.
- ``chunk_XXXXX.json``: per chunk, the ids, sources and sha256 content hashes, and skipped inputs with
  reasons. A chunk whose JSON exists is complete, which makes the run resumable.
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

MESH_SUFFIXES = {".glb", ".gltf", ".obj", ".off", ".ply", ".stl"}
CLIP = 0.1
WAVELET = "bior6.8"


@dataclass(frozen=True)
class Source:
    id: str
    kind: str  # "mesh" or "synth"
    ref: str  # path, or "family:seed"


def list_sources(src: str) -> list[Source]:
    """``synth:FAMILY:N[:SEED]`` or a folder of meshes (recursive, sorted for stable ids)."""
    if src.startswith("synth:"):
        parts = src.split(":")
        family, n = parts[1], int(parts[2])
        seed = int(parts[3]) if len(parts) > 3 else 0
        return [Source(f"{family}_{s:06d}", "synth", f"{family}:{s}") for s in range(seed, seed + n)]
    root = Path(src)
    if not root.is_dir():
        raise FileNotFoundError(f"{src} is neither a folder nor synth:FAMILY:N")
    files = sorted(p for p in root.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
    return [Source(str(p.relative_to(root).with_suffix("")).replace(os.sep, "__"), "mesh", str(p)) for p in files]


def _encode(source: Source, resolution: int, levels: int) -> dict:
    """Worker: one source → coarse/detail arrays, or the reason it was skipped."""
    import torch

    from wavediff.models.errors import WavediffError
    from wavediff.models.representation import wavelet

    torch.set_num_threads(1)
    try:
        if source.kind == "synth":
            from wavediff.models.data.shapes import make_shape

            family, seed = source.ref.split(":")
            shape = make_shape(family, int(seed))
            volume = shape.tsdf(resolution, CLIP)
            parts = shape.part_boxes()
            digest = hashlib.sha256(volume.tobytes()).hexdigest()
        else:
            from wavediff.models.representation.mesh_io import load_normalized
            from wavediff.models.representation.tsdf import compute_tsdf

            data = Path(source.ref).read_bytes()
            digest = hashlib.sha256(data).hexdigest()
            volume = compute_tsdf(load_normalized(source.ref), resolution, CLIP)
            parts = None
        with torch.no_grad():
            coarse, detail = wavelet.coarse_detail(torch.from_numpy(volume)[None, None], levels, WAVELET)
        return {"id": source.id, "source": source.ref, "sha256": digest, "parts": parts,
                "coarse": coarse[0, 0].numpy(), "detail": detail[0, 0].numpy()}
    except (WavediffError, ValueError, OSError) as exc:
        return {"id": source.id, "source": source.ref, "skipped": f"{type(exc).__name__}: {exc}"}


@dataclass(frozen=True)
class DatasetConfig:
    resolution: int
    levels: int
    wavelet: str
    clip: float
    coarse_size: int
    detail_size: int


def _one_thread_each() -> None:
    """Parallel across shapes, not inside one: N workers × N numba threads would oversubscribe."""
    import numba

    numba.set_num_threads(1)


def prepare(src: str, out: Path | str, resolution: int = 256, levels: int = 3, workers: int = 1,
            chunk_size: int = 64) -> dict:
    """Build (or resume) the dataset; returns counts. Bad inputs are skipped and listed, never fatal."""
    from wavediff.models.representation.wavelet import pyramid_sizes

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = pyramid_sizes(resolution, levels, WAVELET)
    config = DatasetConfig(resolution, levels, WAVELET, CLIP, sizes[-1], sizes[-2])
    cfg_path = out / "dataset.json"
    if cfg_path.exists():
        existing = json.loads(cfg_path.read_text())
        if existing != asdict(config):
            raise ValueError(f"{out} holds a dataset with another config: {existing}")
    cfg_path.write_text(json.dumps(asdict(config), indent=1))
    sources = list_sources(src)
    chunks = [sources[i:i + chunk_size] for i in range(0, len(sources), chunk_size)]
    done = kept = skipped = 0
    bar = tqdm(total=len(sources), desc="prepare", unit="shape")
    pool = ProcessPoolExecutor(workers, initializer=_one_thread_each) if workers > 1 else None
    try:
        for ci, chunk in enumerate(chunks):
            meta_path = out / f"chunk_{ci:05d}.json"
            if meta_path.exists():
                meta = json.loads(meta_path.read_text())
                kept += len(meta["shapes"])
                skipped += len(meta["skipped"])
                done += len(chunk)
                bar.update(len(chunk))
                continue
            args = [(s, resolution, levels) for s in chunk]
            results = pool.map(_encode, *zip(*args, strict=True)) if pool else (_encode(*a) for a in args)
            good, bad = [], []
            for r in results:
                (bad if "skipped" in r else good).append(r)
                bar.update(1)
            if good:
                np.save(out / f"chunk_{ci:05d}.coarse.npy", np.stack([g["coarse"] for g in good]))
                np.save(out / f"chunk_{ci:05d}.detail.npy", np.stack([g["detail"] for g in good]))
            meta = {
                "shapes": [{k: g[k] for k in ("id", "source", "sha256", "parts")} for g in good],
                "skipped": [{"id": b["id"], "source": b["source"], "reason": b["skipped"]} for b in bad],
            }
            meta_path.write_text(json.dumps(meta))  # written last: marks the chunk complete
            kept += len(good)
            skipped += len(bad)
            done += len(chunk)
    finally:
        bar.close()
        if pool:
            pool.shutdown()
    return {"out": str(out), "shapes": kept, "skipped": skipped, "chunks": len(chunks), **asdict(config)}
