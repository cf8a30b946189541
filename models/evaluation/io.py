"""Read a folder of shapes as one stack of point clouds.

Meshes (.obj .off .stl .glb .gltf, and .ply with faces) are sampled on their surface; point clouds
(.npy of shape (N, 3), and .ply without faces) are used exactly as stored, never resampled.

Seeds: the sample of a mesh depends only on (seed, stream, file name), so adding or removing files
never changes the others, and the same mesh in two folders (``stream`` differs per folder) gets two
independent samples — the CD between a mesh and itself is then the sampling noise floor, not 0.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wavediff.models.evaluation.sampling import DEFAULT_POINTS, sample_surface

MESH_SUFFIXES = (".obj", ".off", ".stl", ".glb", ".gltf", ".ply")
POINT_SUFFIXES = (".npy",)
STREAMS = {"generated": 0, "inputs": 0, "reference": 1, "outputs": 1, "train": 1}


@dataclass
class ShapeSet:
    """Shapes of one folder, sorted by file name: ``points`` is (M, N, 3) float32."""

    names: list[str]
    paths: list[Path]
    points: np.ndarray
    sampled: list[bool] = field(default_factory=list)  # True where the points were sampled from a mesh

    def __len__(self) -> int:
        return len(self.names)


def file_seed(seed: int, stream: int, name: str) -> np.random.SeedSequence:
    """The seed of one file's sample: a pure function of (seed, stream, file name)."""
    return np.random.SeedSequence([int(seed), int(stream), zlib.crc32(name.encode("utf-8"))])


def ply_face_count(path: Path) -> int:
    """Faces declared in a PLY header (ASCII even in binary PLY); 0 for a point-only PLY."""
    with open(path, "rb") as fh:
        header = b""
        while b"end_header" not in header:
            chunk = fh.read(4096)
            if not chunk:
                break
            header += chunk
            if len(header) > 1 << 20:
                break
    match = re.search(rb"^element\s+face\s+(\d+)", header.split(b"end_header")[0], flags=re.MULTILINE)
    return int(match.group(1)) if match else 0


def load_points_file(path: Path) -> np.ndarray:
    """An (N, 3) float32 point cloud from .npy or point-only .ply, exactly as stored."""
    if path.suffix.lower() == ".npy":
        pts = np.load(path, allow_pickle=False)
    else:
        import trimesh

        pts = np.asarray(trimesh.load(str(path), process=False).vertices)
    pts = np.asarray(pts)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"{path}: expected an (N, 3) point cloud, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{path}: point cloud has NaN or infinite coordinates")
    return pts.astype(np.float32)


def is_point_file(path: Path) -> bool:
    suffix = path.suffix.lower()
    return suffix in POINT_SUFFIXES or (suffix == ".ply" and ply_face_count(path) == 0)


def load_shape(path: Path, n_points: int, seed: np.random.SeedSequence) -> tuple[np.ndarray, bool]:
    """(points, sampled): a point file as stored, or ``n_points`` sampled on a mesh's surface."""
    if is_point_file(path):
        return load_points_file(path), False
    from wavediff.models.representation.mesh_io import load_mesh

    return sample_surface(load_mesh(path), n_points, seed=np.random.default_rng(seed)), True


def list_shapes(folder: Path) -> list[Path]:
    """Shape files directly in ``folder`` (not recursive), sorted by name; file stems must be unique."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"not a folder: {folder}")
    files = sorted(p for p in folder.iterdir()
                   if p.is_file() and p.suffix.lower() in MESH_SUFFIXES + POINT_SUFFIXES)
    if not files:
        raise ValueError(f"{folder} holds no meshes ({', '.join(MESH_SUFFIXES)}) or point clouds (.npy)")
    stems: dict[str, Path] = {}
    for p in files:
        if p.stem in stems:
            raise ValueError(f"{folder}: two files share the name {p.stem!r}: {stems[p.stem].name}, {p.name}")
        stems[p.stem] = p
    return files


def _load_one(args: tuple[Path, int, np.random.SeedSequence]) -> tuple[np.ndarray, bool]:
    return load_shape(*args)


def load_shape_folder(folder: str | Path, n_points: int = DEFAULT_POINTS, seed: int = 0, stream: int = 0,
                      *, workers: int = 1, progress: bool = False) -> ShapeSet:
    """Every shape of ``folder`` as one (M, N, 3) stack; all clouds must end up with the same N."""
    from tqdm import tqdm

    files = list_shapes(Path(folder))
    tasks = [(p, int(n_points), file_seed(seed, stream, p.name)) for p in files]
    bar = {"total": len(tasks), "desc": f"load {Path(folder).name}", "unit": "shape", "disable": not progress}
    if workers > 1 and len(tasks) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(tasks)), mp_context=mp.get_context("spawn")) as ex:
            loaded = list(tqdm(ex.map(_load_one, tasks, chunksize=4), **bar))
    else:
        loaded = [_load_one(t) for t in tqdm(tasks, **bar)]
    sizes = {len(p) for p, _ in loaded}
    if len(sizes) > 1:
        counts = ", ".join(f"{f.name}: {len(p)}" for f, (p, _) in list(zip(files, loaded, strict=True))[:5])
        raise ValueError(f"{folder}: point clouds differ in size ({counts}, ...); every shape needs the same "
                         f"number of points (point files are never resampled)")
    return ShapeSet(names=[p.stem for p in files], paths=files,
                    points=np.stack([p for p, _ in loaded]), sampled=[s for _, s in loaded])
