"""TSDF volume → triangle mesh in the normalised [-1, 1] frame (scikit-image marching cubes)."""

from __future__ import annotations

import numpy as np
import trimesh
from skimage import measure

from wavediff.models.errors import EmptySurface


def volume_to_mesh(volume: np.ndarray, level: float = 0.0) -> trimesh.Trimesh:
    """Extract the zero level set of an (N,N,N) TSDF sampled on ``linspace(-1, 1, N)`` ('ij').

    Vertices come back in the sampling frame (not voxel indices, not the authors' half-size
    frame) and triangles face outward (negative = inside).
    """
    vol = np.asarray(volume, dtype=np.float32)
    if vol.ndim != 3:
        raise ValueError(f"expected a 3-D volume, got shape {vol.shape}")
    if not np.isfinite(vol).all():
        raise EmptySurface("volume has non-finite values")
    if not (vol.min() < level < vol.max()):
        raise EmptySurface("volume has no zero crossing: the shape is empty or fills the whole frame")
    n = vol.shape[0]
    h = 2.0 / (n - 1)
    verts, faces, _normals, _ = measure.marching_cubes(vol, level=level, spacing=(h, h, h))
    verts = verts - 1.0
    # skimage orders triangles so that normals point toward increasing values, i.e. outward for a
    # negative-inside TSDF; faces[:, ::-1] would be needed for the opposite convention.
    mesh = trimesh.Trimesh(verts, faces, process=True)
    if len(mesh.faces) == 0:
        raise EmptySurface("marching cubes produced no triangles")
    return mesh
