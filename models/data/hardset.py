"""Hard uploads: surfaces with no inside for a winding number to find, as people export them.

Built at run time, deterministically, from meshes a caller passes (the shared real furniture in tests and
``benchmarks/bench_hard_uploads.py``) or generated here from boxes and planes, so nothing third-party is
copied into the repository. Each variant names the export habit it stands for:

- ``holes`` / ``open_side``: faces deleted at random, or every face facing one way (a scan missing a side);
- ``single_sided``: each part reduced to the faces on one side of its thinnest axis (planes, no thickness);
- ``double_sided``: every face stored twice with opposite winding, the copy on its own vertices and in a
  random order (SketchUp / 3D Warehouse / ShapeNet); its winding number cancels to 0 everywhere;
- ``floating``: parts pushed apart, plus small cubes in the air;
- and three generated chairs and tables (:data:`GENERATED`): a sheet-metal chair of single planes, a chair of
  rods thinner than a voxel of the bundled models' 64³ grid, a table whose legs run up into its top.

Here (in the package, not ``benchmarks/``) so that tests and the benchmark build the same cases.
All meshes come back normalised (longest side spanning [-0.9, 0.9]), as an upload is before its TSDF.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from wavediff.models.representation.mesh_io import normalize_mesh

MODEL_VOXEL = 2.0 / 63  # a voxel of the bundled models' 64³ grid in the normalised frame


def _mesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)


def _normals(mesh: trimesh.Trimesh) -> np.ndarray:
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def _keep(mesh: trimesh.Trimesh, keep: np.ndarray) -> trimesh.Trimesh:
    return normalize_mesh(_mesh(mesh.vertices, np.asarray(mesh.faces)[keep]))


def _welded_parts(mesh: trimesh.Trimesh) -> np.ndarray:
    """Per face, its connected component once vertices at equal positions are welded."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    _, ids = np.unique(np.asarray(mesh.vertices), axis=0, return_inverse=True)
    f = ids.reshape(-1)[np.asarray(mesh.faces)]
    nf = len(f)
    rows = np.repeat(np.arange(nf), 3)
    graph = coo_matrix((np.ones(3 * nf), (rows, nf + f.ravel())), shape=(nf + ids.max() + 1,) * 2)
    _, labels = connected_components(graph, directed=False)
    return labels[:nf]


def with_holes(mesh: trimesh.Trimesh, fraction: float = 0.1, seed: int = 0) -> trimesh.Trimesh:
    """``fraction`` of the faces deleted at random: holes."""
    rng = np.random.default_rng(seed)
    return _keep(mesh, rng.random(len(mesh.faces)) >= fraction)


def open_side(mesh: trimesh.Trimesh, axis: int = 2) -> trimesh.Trimesh:
    """Every face facing −``axis`` deleted: each box misses a side (by default its back)."""
    return _keep(mesh, _normals(mesh)[:, axis] > -0.5)


def single_sided(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Each welded part keeps only the faces facing + its thinnest axis: a board becomes one plane."""
    parts = _welded_parts(mesh)
    n = _normals(mesh)
    v = np.asarray(mesh.vertices)
    keep = np.zeros(len(mesh.faces), dtype=bool)
    for p in np.unique(parts):
        sel = parts == p
        used = v[np.asarray(mesh.faces)[sel].ravel()]
        axis = int(np.argmin(np.ptp(used, axis=0)))
        keep |= sel & (n[:, axis] > 0.5)
    return _keep(mesh, keep)


def double_sided(mesh: trimesh.Trimesh, seed: int = 0) -> trimesh.Trimesh:
    """Every face twice, the reversed copy on its own vertices; which copy comes first is random per face,
    so that keeping the first of each pair does not give the original orientation back."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    flip = np.random.default_rng(seed).random(len(f)) < 0.5
    front = np.where(flip[:, None], f[:, ::-1], f)
    back = front[:, ::-1] + len(v)
    faces = np.empty((2 * len(f), 3), dtype=np.int64)
    faces[0::2], faces[1::2] = front, back
    return normalize_mesh(_mesh(np.vstack([v, v]), faces))


def floating(mesh: trimesh.Trimesh, spread: float = 0.12, cubes: int = 4, seed: int = 0) -> trimesh.Trimesh:
    """Welded parts pushed ``spread`` apart from the centre (a part on its own stays), plus ``cubes`` small
    cubes (two model voxels wide) floating beside the shape."""
    parts = _welded_parts(mesh)
    v, f = np.asarray(mesh.vertices, dtype=np.float64).copy(), np.asarray(mesh.faces)
    centre = v[f.ravel()].mean(axis=0)
    for p in np.unique(parts):
        idx = np.unique(f[parts == p])
        v[idx] += spread * (v[idx].mean(axis=0) - centre)
    rng = np.random.default_rng(seed)
    extra = []
    for _ in range(cubes):
        cube = trimesh.creation.box(extents=(2 * MODEL_VOXEL,) * 3)
        cube.apply_translation(rng.uniform(-0.8, 0.8, 3) * np.ptp(v, axis=0) / 1.8)
        extra.append(cube)
    return normalize_mesh(trimesh.util.concatenate([_mesh(v, f), *extra]))


def _boxes(boxes: list[tuple[tuple[float, float, float], tuple[float, float, float]]]) -> trimesh.Trimesh:
    """Closed, outward boxes given as (lo, hi) corners, each its own body."""
    out = []
    for lo, hi in boxes:
        b = trimesh.creation.box(extents=np.subtract(hi, lo))
        b.apply_translation(np.add(lo, hi) / 2)
        out.append(b)
    return trimesh.util.concatenate(out)


def _chair_boxes(leg: float, board: float) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """A chair 0.9 wide and deep, seat at 0.9 (y), back up to 1.8: legs ``leg`` square, boards ``board`` thick."""
    w, seat = 0.45, 0.0
    legs = [((x - leg / 2, -0.9, z - leg / 2), (x + leg / 2, seat, z + leg / 2))
            for x in (-w + leg, w - leg) for z in (-w + leg, w - leg)]
    return [*legs, ((-w, seat, -w), (w, seat + board, w)),
            ((-w, seat + board, -w), (w, 0.9, -w + board))]


def sheet_metal_chair() -> trimesh.Trimesh:
    """A chair of single-sided planes: seat, back, and each leg an L of two strips (bent sheet)."""
    quads = []

    def quad(a, b, c, d) -> None:
        quads.append(np.array([a, b, c, d], dtype=float))

    w, leg = 0.45, 0.08
    quad((-w, 0.0, -w), (-w, 0.0, w), (w, 0.0, w), (w, 0.0, -w))  # seat, facing up
    quad((-w, 0.0, -w), (w, 0.0, -w), (w, 0.9, -w), (-w, 0.9, -w))  # back, facing forward
    for sx in (-1, 1):
        for sz in (-1, 1):
            x, z = sx * (w - 0.02), sz * (w - 0.02)
            quad((x, -0.9, z), (x, 0.0, z), (x - sx * leg, 0.0, z), (x - sx * leg, -0.9, z))
            quad((x, -0.9, z), (x, 0.0, z), (x, 0.0, z - sz * leg), (x, -0.9, z - sz * leg))
    v = np.concatenate(quads)
    f = np.concatenate([[[4 * i, 4 * i + 1, 4 * i + 2], [4 * i, 4 * i + 2, 4 * i + 3]] for i in range(len(quads))])
    return normalize_mesh(_mesh(v, f))


def thin_rod_chair(width: float = 0.4 * MODEL_VOXEL) -> trimesh.Trimesh:
    """A closed, outward chair of rods ``width`` square (0.4 of a 64³ voxel by default): legs, a seat frame
    with a cross, and a back frame, each rod its own body, no voxel centre of a 64³ grid inside most of them."""
    t, w = width, 0.45
    rods = [((x - t / 2, -0.9, z - t / 2), (x + t / 2, 0.0, z + t / 2)) for x in (-w, w) for z in (-w, w)]
    rods += [((-w, 0.0, z - t / 2), (w, t, z + t / 2)) for z in (-w, 0.0, w)]
    rods += [((x - t / 2, 0.0, -w), (x + t / 2, t, w)) for x in (-w, 0.0, w)]
    rods += [((x - t / 2, t, -w - t / 2), (x + t / 2, 0.9, -w + t / 2)) for x in (-w, 0.0, w)]
    rods += [((-w, 0.9 - t, -w - t / 2), (w, 0.9, -w + t / 2))]
    return normalize_mesh(_boxes(rods))


def interpenetrating_table() -> trimesh.Trimesh:
    """A table whose legs run up into its top and whose stretcher runs into its legs (faces hidden inside the
    solid, winding number 2 where parts overlap); every part a closed, outward box."""
    legs = [((x - 0.06, -0.42, z - 0.06), (x + 0.06, 0.38, z + 0.06)) for x in (-0.75, 0.75) for z in (-0.4, 0.4)]
    stretcher = ((-0.75, -0.2, -0.03), (0.75, -0.14, 0.03))
    return normalize_mesh(_boxes([((-0.9, 0.3, -0.5), (0.9, 0.42, 0.5)), *legs, stretcher]))


def _table_closed() -> trimesh.Trimesh:
    """:func:`interpenetrating_table`'s shape as boxes that only touch (legs end under the top)."""
    legs = [((x - 0.06, -0.42, z - 0.06), (x + 0.06, 0.3, z + 0.06)) for x in (-0.75, 0.75) for z in (-0.4, 0.4)]
    stretcher = ((-0.69, -0.2, -0.03), (0.69, -0.14, 0.03))
    return normalize_mesh(_boxes([((-0.9, 0.3, -0.5), (0.9, 0.42, 0.5)), *legs, stretcher]))


def box_chair() -> trimesh.Trimesh:
    """A closed, outward chair of separate boxes (legs 2.5 model voxels square, boards 2 thick): the closed
    original of the generated cases and a source for the variants."""
    return normalize_mesh(_boxes(_chair_boxes(2.5 * MODEL_VOXEL, 2 * MODEL_VOXEL)))


# Variants of a given (closed) mesh: name -> builder.
VARIANTS: dict[str, Callable[[trimesh.Trimesh], trimesh.Trimesh]] = {
    "holes": with_holes,
    "open_side": open_side,
    "single_sided": single_sided,
    "double_sided": double_sided,
    "floating": floating,
}

# Generated cases: name -> (hard mesh, its closed original, the model that should invert it).
GENERATED: dict[str, tuple[Callable[[], trimesh.Trimesh], Callable[[], trimesh.Trimesh], str]] = {
    "sheet_metal_chair": (sheet_metal_chair, box_chair, "chair"),
    "thin_rod_chair": (thin_rod_chair, lambda: thin_rod_chair(2.5 * MODEL_VOXEL), "chair"),
    "interpenetrating_table": (interpenetrating_table, _table_closed, "table"),
}
