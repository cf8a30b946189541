"""Mesh folder or procedural family → chunked coarse/detail coefficient dataset.

Layout of OUT:
- ``dataset.json``: representation config (resolution, levels, wavelet, clip, sizes).
- ``chunk_XXXXX.coarse.npy`` (k, C, C, C) and ``chunk_XXXXX.detail.npy`` (k, D, D, D), float32,
  memory-mappable so training streams them without loading the set into RAM.
- ``chunk_XXXXX.json``: per chunk, the ids, sources and sha256 content hashes, and skipped inputs with
  reasons. A chunk whose JSON exists is complete, which makes the run resumable.
- ``failures.tsv``: every input that was skipped (id, path, reason), rewritten at the end of each run.

At scale, ``shard=(k, n)`` prepares the k-th of n disjoint parts (by a hash of each shape's id, so a shape
keeps its shard when the folder grows), one per machine or process, and :func:`merge` joins the parts.
ShapeNetCore folders (v2 ``SYNSET/MODEL_ID/models/model_normalized.obj``, v1 ``SYNSET/MODEL_ID/model.obj``)
are read as one shape per model, named by its model id, and ``split`` keeps the ids a split file lists.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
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


SHAPENET_FILES = (("models", "model_normalized.obj"), ("model.obj",))  # v2, then v1, under SYNSET/MODEL_ID/
SYNSET = re.compile(r"\d{8}")  # a WordNet synset offset, ShapeNet's category folder (03001627: chair)


def list_sources(src: str, shard: tuple[int, int] | None = None, split: set[str] | None = None) -> list[Source]:
    """``synth:FAMILY:N[:SEED]`` or a folder of meshes (recursive, sorted for stable ids; a ShapeNetCore
    folder gives one source per model); ``shard`` and ``split`` keep a part of them."""
    if src.startswith("synth:"):
        parts = src.split(":")
        family, n = parts[1], int(parts[2])
        seed = int(parts[3]) if len(parts) > 3 else 0
        sources = [Source(f"{family}_{s:06d}", "synth", f"{family}:{s}") for s in range(seed, seed + n)]
    else:
        root = Path(src)
        if not root.is_dir():
            raise FileNotFoundError(f"{src} is neither a folder nor synth:FAMILY:N")
        sources = shapenet_sources(root) or [
            Source(str(p.relative_to(root).with_suffix("")).replace(os.sep, "__"), "mesh", str(p))
            for p in sorted(p for p in root.rglob("*") if p.suffix.lower() in MESH_SUFFIXES and p.is_file())]
    if split is not None:
        sources = [s for s in sources if s.id in split]
    if shard is not None:
        sources = [s for s in sources if shard_of(s.id, shard[1]) == shard[0]]
    return sources


def shapenet_sources(root: Path) -> list[Source]:
    """One source per ShapeNetCore model under ``root`` (the root itself, a synset folder, or a folder of
    synsets), its id the model id; empty when ``root`` is no ShapeNet folder. v2's file wins over v1's."""
    found: dict[str, Path] = {}
    for names in SHAPENET_FILES:
        for path in sorted(root.rglob(names[-1])):
            model_dir = path.parent.parent if len(names) == 2 else path.parent
            if (len(names) == 2 and path.parent.name != names[0]) or not SYNSET.fullmatch(model_dir.parent.name):
                continue
            found.setdefault(model_dir.name, path)
    return [Source(model_id, "mesh", str(path)) for model_id, path in sorted(found.items())]


def shard_of(shape_id: str, n: int) -> int:
    """The shard (1..n) a shape belongs to: a hash of its id, so that the same shape lands in the same shard
    on every machine and whatever else the folder holds."""
    return int(hashlib.sha256(shape_id.encode()).hexdigest()[:12], 16) % n + 1


def parse_shard(text: str) -> tuple[int, int]:
    """``k/n`` → (k, n), with 1 ≤ k ≤ n."""
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard takes k/n (e.g. 1/4), not {text!r}") from None
    if not 1 <= k <= n:
        raise ValueError(f"--shard {text}: k must be between 1 and n")
    return k, n


def read_split(path: Path | str, name: str | None = None) -> set[str]:
    """Model ids of a split file: one id per line ('#' comments), or ShapeNet's CSV (``id,synsetId,
    subSynsetId,modelId,split``), whose rows of split ``name`` (train, val or test) are kept."""
    text = Path(path).read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if lines and "modelId" in lines[0].split(","):
        header = lines[0].split(",")
        mi, si = header.index("modelId"), header.index("split") if "split" in header else None
        rows = [ln.split(",") for ln in lines[1:]]
        return {r[mi] for r in rows if name is None or si is None or r[si] == name}
    return set(lines)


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
    except Exception as exc:  # a parser's own failure on a broken file: reported, and the run goes on
        return {"id": source.id, "source": source.ref, "skipped": f"unreadable ({type(exc).__name__}: {exc})"}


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
            chunk_size: int = 64, shard: tuple[int, int] | None = None, split: set[str] | None = None) -> dict:
    """Build (or resume) the dataset; returns counts. Bad inputs are skipped and listed (``failures.tsv``),
    never fatal."""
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
    sources = list_sources(src, shard, split)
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
    write_failures(out)
    extra = {"shard": f"{shard[0]}/{shard[1]}"} if shard else {}
    return {"out": str(out), "shapes": kept, "skipped": skipped, "chunks": len(chunks), **extra, **asdict(config)}


def write_failures(out: Path) -> Path:
    """``failures.tsv``: id, path and reason of every skipped input of the dataset's chunks."""
    rows = ["id\tpath\treason"]
    for meta_path in sorted(out.glob("chunk_*.json")):
        for bad in json.loads(meta_path.read_text())["skipped"]:
            reason = " ".join(str(bad["reason"]).split())
            rows.append(f"{bad['id']}\t{bad['source']}\t{reason}")
    path = out / "failures.tsv"
    path.write_text("\n".join(rows) + "\n")
    return path


def merge(parts: list[Path | str], out: Path | str) -> dict:
    """Join prepared datasets (the shards of one set) into ``out``: their chunks are hard-linked (copied
    across file systems) and renumbered, their configs must agree, and a shape id in two parts is an error."""
    import shutil

    out, parts = Path(out), [Path(p) for p in parts]
    configs = [json.loads((p / "dataset.json").read_text()) for p in parts]
    if any(c != configs[0] for c in configs):
        raise ValueError(f"the parts were prepared with different configs: {configs}")
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} is not empty")
    out.mkdir(parents=True, exist_ok=True)
    seen: dict[str, Path] = {}
    index = kept = skipped = 0
    for part in parts:
        for meta_path in sorted(part.glob("chunk_*.json")):
            meta = json.loads(meta_path.read_text())
            for shape in meta["shapes"]:
                if shape["id"] in seen:
                    raise ValueError(f"shape {shape['id']!r} is in both {seen[shape['id']]} and {part}")
                seen[shape["id"]] = part
            stem = meta_path.name[: -len(".json")]
            for suffix in (".coarse.npy", ".detail.npy"):
                if (part / f"{stem}{suffix}").exists():
                    try:
                        os.link(part / f"{stem}{suffix}", out / f"chunk_{index:05d}{suffix}")
                    except OSError:
                        shutil.copyfile(part / f"{stem}{suffix}", out / f"chunk_{index:05d}{suffix}")
            (out / f"chunk_{index:05d}.json").write_text(json.dumps(meta))
            kept, skipped, index = kept + len(meta["shapes"]), skipped + len(meta["skipped"]), index + 1
    (out / "dataset.json").write_text(json.dumps(configs[0], indent=1))
    (out / "merged_from.json").write_text(json.dumps([str(p) for p in parts], indent=1))
    write_failures(out)
    return {"out": str(out), "shapes": kept, "skipped": skipped, "chunks": index, "parts": len(parts), **configs[0]}
