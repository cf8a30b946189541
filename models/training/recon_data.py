"""Training sets for the reconstruction encoders: for each shape of a prepared procedural dataset, surface
points and renders at random views, beside its coarse volume C (the regression target).

The shapes are rebuilt from their ids (``chair_000005`` → ``make_shape('chair', 5)``) at the dataset's
resolution, so points and renders come from exactly the surface that C encodes. Layout of ``out``:
``points.npy`` (S, P, 3) float16 in the mesh frame, ``images.npy`` (S, V, 2, 64, 64) float16 as
:func:`prepare_image` gives them, ``views.npy`` (S, V, 2) yaw/pitch in degrees, ``coarse.npy`` (S, C, C, C)
float32, ``meta.json``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

YAW_RANGE = (0.0, 360.0)
PITCH_RANGE = (0.0, 45.0)
RENDER_SIZE = 128


def parse_id(shape_id: str) -> tuple[str, int]:
    family, _, seed = shape_id.rpartition("_")
    if not family or not seed.isdigit():
        raise ValueError(f"{shape_id!r} is not a procedural shape id (family_seed)")
    return family, int(seed)


def random_color(rng: np.random.Generator) -> tuple[float, float, float]:
    return tuple(float(c) for c in rng.uniform(0.35, 0.95, 3))  # type: ignore[return-value]


def render_views(mesh: object, views: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(V, 2) yaw/pitch → (V, 2, 64, 64) encoder images, each in a random object colour."""
    from wavediff.models.evaluation.render import render_mesh
    from wavediff.models.representation.inputs import prepare_image

    return np.stack([prepare_image(render_mesh(mesh, RENDER_SIZE, color=random_color(rng), yaw_deg=float(y),
                                               pitch_deg=float(p))) for y, p in views])


def _one(task: tuple[str, int, int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.evaluation.sampling import sample_surface
    from wavediff.models.representation.meshing import volume_to_mesh

    shape_id, resolution, n_points, n_views, seed = task
    family, s = parse_id(shape_id)
    rng = np.random.default_rng([seed, s])
    mesh = volume_to_mesh(make_shape(family, s).tsdf(resolution))
    points = sample_surface(mesh, n_points, seed=rng).astype(np.float16)
    views = np.stack([rng.uniform(*YAW_RANGE, n_views), rng.uniform(*PITCH_RANGE, n_views)], axis=1)
    return points, render_views(mesh, views, rng).astype(np.float16), views.astype(np.float32)


def build_recon_set(dataset: str | Path, out: str | Path, n_points: int = 8192, n_views: int = 8,
                    seed: int = 0, workers: int = 1, limit: int | None = None) -> dict[str, object]:
    """Write the set (see the module docstring); returns its meta."""
    from tqdm import tqdm

    from wavediff.models.data.dataset import CoefficientDataset

    ds = CoefficientDataset(dataset)
    n = len(ds) if limit is None else min(limit, len(ds))
    resolution = int(ds.config["resolution"])
    tasks = [(ds.ids[i], resolution, n_points, n_views, seed) for i in range(n)]
    if workers > 1:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            rows = list(tqdm(ex.map(_one, tasks, chunksize=8), total=n, desc="recon set", unit="shape"))
    else:
        rows = [_one(t) for t in tqdm(tasks, desc="recon set", unit="shape")]
    target = Path(out)
    target.mkdir(parents=True, exist_ok=True)
    np.save(target / "points.npy", np.stack([r[0] for r in rows]))
    np.save(target / "images.npy", np.stack([r[1] for r in rows]))
    np.save(target / "views.npy", np.stack([r[2] for r in rows]))
    np.save(target / "coarse.npy", np.stack([ds[i][0] for i in range(n)]).astype(np.float32))
    meta = {"dataset": str(dataset), "ids": ds.ids[:n], "resolution": resolution, "points": n_points,
            "views": n_views, "seed": seed, "yaw_range": YAW_RANGE, "pitch_range": PITCH_RANGE,
            "render_size": RENDER_SIZE}
    (target / "meta.json").write_text(json.dumps(meta, indent=1))
    return meta
