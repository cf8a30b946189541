"""TSDF volume → triangle mesh in the normalised [-1, 1] frame (scikit-image marching cubes).

Joining (``join_gaps``): a 64³ coarse volume tends to thin a chair's legs, slats and stretchers until the zero
level set parts, so a generated chair comes out in pieces (52.5% of the bundled chair v5's samples are one
piece, where its training chairs are 92.5%). Where the zero level set falls into pieces, the surface is taken
instead at the lowest level in steps of :data:`JOIN_STEP` up to ``join_gaps`` at which it is one piece: a
dilation by at most ``join_gaps`` (TSDF units; a 64³ voxel is 0.032), applied only to shapes that need it, so
whole shapes keep their exact zero level set. A shape that no such level joins keeps its zero level set.
``join_gaps=0`` is the plain zero level set of the paper.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage
from skimage import measure

from wavediff.models.errors import EmptySurface

JOIN_STEP = 0.01  # TSDF units between the levels joining tries
_FULL_3D = np.ones((3, 3, 3), dtype=bool)  # 26-connectivity: any two inside voxels that touch


def volume_to_mesh(volume: np.ndarray, level: float = 0.0, join_gaps: float = 0.0) -> trimesh.Trimesh:
    """Extract the ``level`` set of an (N,N,N) TSDF sampled on ``linspace(-1, 1, N)`` ('ij'); with
    ``join_gaps`` > 0, a surface in pieces is joined as the module docstring says.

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


def _marching_cubes(vol: np.ndarray, level: float) -> trimesh.Trimesh:
    n = vol.shape[0]
    h = 2.0 / (n - 1)
    verts, faces, _normals, _ = measure.marching_cubes(vol, level=level, spacing=(h, h, h))
    verts = verts - 1.0
    # skimage orders triangles so that normals point toward increasing values, i.e. outward for a
    # negative-inside TSDF; faces[:, ::-1] would be needed for the opposite convention.
    mesh = trimesh.Trimesh(verts, faces, process=True)
    if len(mesh.faces) == 0:
        raise EmptySurface("marching cubes produced no triangles")
    mesh.metadata["iso_level"] = round(float(level), 6)
    return mesh
