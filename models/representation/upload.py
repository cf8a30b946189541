"""An uploaded mesh file → what the networks need of it: its TSDF on the model's grid and a surface sample.

This is the only stage whose cost an upload decides (parsing, then the distance field over every face),
so it is one function of plain arrays, without torch: a worker can run it in a child process with a time
and memory budget (:mod:`wavediff.worker.sandbox`) and get back a few megabytes, never the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from wavediff.models.representation import Interior

if TYPE_CHECKING:
    import trimesh

SURFACE_POINTS = 2048  # what the inversion's Chamfer distance compares


@dataclass(frozen=True)
class MeshVolume:
    """An upload, normalised (longest side spans [-0.9, 0.9]) and sampled on the model's grid."""

    tsdf: np.ndarray  # (R, R, R) float32, 'ij' order on linspace(-1, 1, R)
    surface: np.ndarray  # (SURFACE_POINTS, 3) float32 points on the normalised surface
    faces: int  # of the uploaded mesh, for logs and job metadata
    # (4, 4) M with [x_model, 1] = M [x_input, 1] (frame.py): how a result goes back onto the upload
    model_from_input: np.ndarray | None = None


def mesh_volume(data: bytes, file_type: str | None, resolution: int, clip: float,
                max_faces: int | None = None, interior: Interior = "faces", up: str = "+y") -> MeshVolume:
    """Parse, validate, turn ``up`` to +y and normalise ``data`` (:mod:`.frame`; for +y exactly
    ``load_normalized``), then its TSDF and surface sample (deterministic), keeping the 4×4 of that map."""
    from dataclasses import replace

    from wavediff.models.representation.frame import load_in_model_frame

    mesh, model_from_input = load_in_model_frame(data, file_type=file_type, max_faces=max_faces, up=up)
    return replace(volume_of_mesh(mesh, resolution, clip, interior), model_from_input=model_from_input)


def volume_of_mesh(mesh: trimesh.Trimesh, resolution: int, clip: float, interior: Interior = "faces") -> MeshVolume:
    """A normalised mesh's TSDF (``interior`` as in :func:`compute_tsdf`) and surface sample."""
    from wavediff.models.evaluation.sampling import sample_surface
    from wavediff.models.representation.tsdf import compute_tsdf

    sdf = compute_tsdf(mesh, resolution, clip, interior).astype(np.float32, copy=False)
    surface = np.asarray(sample_surface(mesh, SURFACE_POINTS, seed=0), dtype=np.float32)
    return MeshVolume(sdf, surface, int(len(mesh.faces)))
