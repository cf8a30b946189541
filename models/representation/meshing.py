"""TSDF volume → triangle mesh in the normalised [-1, 1] frame (scikit-image marching cubes).

Joining (``join_gaps``): a 64³ coarse volume tends to thin a chair's legs, slats and stretchers until the zero
level set parts, so a generated chair comes out in pieces (52.5% of the bundled chair v5's samples are one
piece, where its training chairs are 92.5%). Where the zero level set falls into pieces, the surface is taken
instead at the lowest level in steps of :data:`JOIN_STEP` up to ``join_gaps`` at which it is one piece: a
dilation by at most ``join_gaps`` (TSDF units; a 64³ voxel is 0.032), applied only to shapes that need it, so
whole shapes keep their exact zero level set. A shape that no such level joins keeps its zero level set.
``join_gaps=0`` is the plain zero level set of the paper.

Smoothing (``upsample``): the surface at the chosen level is taken instead from the field's interpolating cubic
spline on a grid ``upsample`` times finer (:mod:`.upsample`; held inside the range of the grid's own samples
around each point, so that no surface appears where the grid has none), then simplified by quadric edge
collapse (fast-simplification, through trimesh) back to the triangle count of the grid's own surface, so a
mesh costs the same to send. On 20 real chairs an invert job's mesh at 3× lies closer to the input's visible
surface than the grid's own (CD×10³ mean 0.820 → 0.805, worst 2.060 → 1.980; ``docs/inversion_real.md``), for
0.3–0.9 s a shape. The level is chosen on the grid itself, so joining decides as it would at 1×.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage
from skimage import measure

from wavediff.models.errors import EmptySurface
from wavediff.models.representation import MAX_UPSAMPLE
from wavediff.models.representation.upsample import Index3, cubic_upsample

JOIN_STEP = 0.01  # TSDF units between the levels joining tries
_FULL_3D = np.ones((3, 3, 3), dtype=bool)  # 26-connectivity: any two inside voxels that touch


def volume_to_mesh(volume: np.ndarray, level: float = 0.0, join_gaps: float = 0.0,
                   upsample: int = 1) -> trimesh.Trimesh:
    """Extract the ``level`` set of an (N,N,N) TSDF sampled on ``linspace(-1, 1, N)`` ('ij'); with
    ``join_gaps`` > 0, a surface in pieces is joined, and with ``upsample`` > 1 smoothed, as the module
    docstring says.

    Vertices come back in the sampling frame (not voxel indices, not the authors' half-size
    frame) and triangles face outward (negative = inside); ``mesh.metadata["iso_level"]`` is the level used.
    """
    vol = np.asarray(volume, dtype=np.float32)
    if vol.ndim != 3:
        raise ValueError(f"expected a 3-D volume, got shape {vol.shape}")
    if not np.isfinite(vol).all():
        raise EmptySurface("volume has non-finite values")
    if not (vol.min() < level < vol.max()):
        raise EmptySurface("volume has no zero crossing: the shape is empty or fills the whole frame")
    if not 1 <= upsample <= MAX_UPSAMPLE:
        raise ValueError(f"upsample must be between 1 and {MAX_UPSAMPLE}, not {upsample}")
    mesh = _joined(vol, level, join_gaps)
    return mesh if upsample == 1 else smooth_mesh(vol, mesh.metadata["iso_level"], upsample, len(mesh.faces))


def smooth_mesh(vol: np.ndarray, level: float, upsample: int, face_count: int) -> trimesh.Trimesh:
    """The ``level`` set of ``vol``'s cubic spline at ``upsample``× the grid, simplified to ``face_count``
    triangles."""
    lo, hi = _surface_block(vol, level)
    h = 2.0 / (vol.shape[0] - 1)
    fine = _marching_cubes(cubic_upsample(vol, upsample, bounded=True, lo=lo, hi=hi), level,
                           spacing=h / upsample, origin=np.asarray(lo) * h - 1.0)
    # Where the spline passes exactly through the level at a sample, marching cubes emits zero-area triangles
    # that would leave the surface open; the grid's own samples practically never do.
    fine.update_faces(fine.nondegenerate_faces())
    fine.remove_unreferenced_vertices()
    if len(fine.faces) > face_count:
        fine = fine.simplify_quadric_decimation(face_count=face_count)
    fine.metadata["iso_level"] = round(float(level), 6)
    return fine


def _surface_block(vol: np.ndarray, level: float) -> tuple[Index3, Index3]:
    """The first and last sample, per axis, of the block of cells whose corners reach ``level`` (plus one
    sample around it). A bounded spline (:func:`cubic_upsample`) crosses the level nowhere else, so the
    surface lies inside the block and never meets its sides."""
    n = vol.shape[0]
    corners = [vol[a:n - 1 + a, b:n - 1 + b, c:n - 1 + c] for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    active = (np.minimum.reduce(corners) <= level) & (np.maximum.reduce(corners) >= level)
    where = [np.flatnonzero(active.any(axis=tuple(j for j in range(3) if j != axis))) for axis in range(3)]
    lo = np.maximum([w[0] - 1 for w in where], 0)
    hi = np.minimum([w[-1] + 2 for w in where], n - 1)
    return (int(lo[0]), int(lo[1]), int(lo[2])), (int(hi[0]), int(hi[1]), int(hi[2]))


def _joined(vol: np.ndarray, level: float, join_gaps: float) -> trimesh.Trimesh:
    """The ``level`` set, or the lowest level up to ``level + join_gaps`` at which it is one piece."""
    mesh = _marching_cubes(vol, level)
    if join_gaps <= 0 or piece_count(mesh) == 1:
        return mesh
    top = vol.max()
    for k in range(1, int(round(join_gaps / JOIN_STEP)) + 1):
        joined_level = level + k * JOIN_STEP
        if joined_level >= top:
            break
        # Surface pieces are never fewer than the inside's touching voxel sets, so levels whose inside is
        # still apart are skipped without running marching cubes.
        if ndimage.label(vol < joined_level, structure=_FULL_3D)[1] > 1:
            continue
        joined = _marching_cubes(vol, joined_level)
        if piece_count(joined) == 1:
            return joined
    return mesh


def face_components(mesh: trimesh.Trimesh) -> np.ndarray:
    """A component label per face: faces joined by shared edges (vertices merged), so two pieces that only
    touch at a vertex are two."""
    merged = mesh.copy()
    merged.merge_vertices()
    return trimesh.graph.connected_component_labels(merged.face_adjacency, node_count=len(merged.faces))


def piece_count(mesh: trimesh.Trimesh) -> int:
    """Edge-connected pieces of ``mesh`` (0 for an empty one)."""
    return int(face_components(mesh).max()) + 1 if len(mesh.faces) else 0


def _marching_cubes(vol: np.ndarray, level: float, spacing: float | None = None,
                    origin: np.ndarray | float = -1.0) -> trimesh.Trimesh:
    """The ``level`` set of samples ``spacing`` apart from ``origin`` (default: the whole [-1, 1] frame)."""
    h = 2.0 / (vol.shape[0] - 1) if spacing is None else spacing
    verts, faces, _normals, _ = measure.marching_cubes(vol, level=level, spacing=(h, h, h))
    verts = verts + origin
    # skimage orders triangles so that normals point toward increasing values, i.e. outward for a
    # negative-inside TSDF; faces[:, ::-1] would be needed for the opposite convention.
    mesh = trimesh.Trimesh(verts, faces, process=True)
    if len(mesh.faces) == 0:
        raise EmptySurface("marching cubes produced no triangles")
    mesh.metadata["iso_level"] = round(float(level), 6)
    return mesh
