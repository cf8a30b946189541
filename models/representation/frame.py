"""An upload's frame and the model's: the up rotation, the normalisation, and the 4×4 that joins them.

The model sees every shape in one pose and size (``mesh_io``'s normalisation): y up, front toward +z,
centred on the bounding box, longest side spanning [-0.9, 0.9]. A file made with another up axis (CAD,
3-D printing and Blender export z up) is first turned by a proper rotation (det +1, so no mirror and no
change of winding) that takes its up axis to +y:

======  ==========================  ===================================
up      the rotation                the upload's axis that faces front
======  ==========================  ===================================
``+y``  none (glTF's convention)    +z (glTF's front)
``-y``  half turn about x           -z
``+z``  -90° about x: (x, z, -y)    -y (Blender's and 3ds Max's front)
``-z``  +90° about x: (x, -z, y)    +y
``+x``  +90° about z: (-y, x, z)    +z
``-x``  -90° about z: (y, -x, z)    +z
======  ==========================  ===================================

Each is the shortest turn that takes ``up`` to +y (about x for the z ups, so x stays x; about z for the x
ups, so the front stays +z), and a half turn about x for ``-y``. ``+z`` is exactly what Blender's glTF
exporter does with "+Y up", so a z-up file and its glTF export land in the same pose.

Every result records ``model_from_input``, the 4×4 ``M`` (row-major, column vectors) with
``[x_model, 1] = M · [x_input, 1]``: the rotation, then centring and scaling. ``frame='input'`` results are
the model-frame mesh mapped by ``M⁻¹``, so they overlay the upload; ``M`` maps them back.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, get_args

import numpy as np

from wavediff.client.contract import UpAxis

if TYPE_CHECKING:
    import trimesh

# up -> the proper rotation R (rows: the model's x, y, z in the upload's axes): x_model = R @ x_input.
UP_ROTATIONS: dict[str, np.ndarray] = {
    "+y": np.eye(3),
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
    "+z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "-z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "+x": np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "-x": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}
assert set(UP_ROTATIONS) == set(get_args(UpAxis)), "the contract's up axes and the rotations must agree"


def up_rotation(up: str) -> np.ndarray:
    """The 3×3 rotation that takes the ``up`` axis to +y (a copy); ValueError for any other name."""
    try:
        return UP_ROTATIONS[up].copy()
    except KeyError:
        raise ValueError(f"up must be one of {', '.join(UP_ROTATIONS)}, not {up!r}") from None


def normalization_matrix(rotation: np.ndarray, centre: np.ndarray, scale: float) -> np.ndarray:
    """``M`` (4×4): rotate, then ``(x - centre) * scale`` (``mesh_io.box_normalization`` of the turned box)."""
    matrix = np.eye(4)
    matrix[:3, :3] = scale * rotation
    matrix[:3, 3] = -scale * centre
    return matrix


def _parts(matrix: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """``(R, s, c)`` of ``M = [[s R, -s c], [0, 1]]``: exact inverses without ``np.linalg.inv``'s rounding."""
    matrix = np.asarray(matrix, dtype=np.float64)
    scale = float(np.linalg.norm(matrix[0, :3]))  # each row of s R has length s
    return matrix[:3, :3] / scale, scale, -matrix[:3, 3] / scale


def inverse(matrix: np.ndarray) -> np.ndarray:
    """``M⁻¹`` of a normalisation matrix, ``[[Rᵀ/s, Rᵀ c], [0, 1]]``."""
    rotation, scale, centre = _parts(matrix)
    out = np.eye(4)
    out[:3, :3] = rotation.T / scale
    out[:3, 3] = rotation.T @ centre
    return out


def _turned(points: np.ndarray, up: str) -> np.ndarray:
    """``points`` turned so that ``up`` is +y; for ``+y`` the very same array, so nothing is rounded."""
    return points if up == "+y" else points @ up_rotation(up).T


def to_model_frame(mesh: trimesh.Trimesh, up: str = "+y") -> tuple[trimesh.Trimesh, np.ndarray]:
    """``(mesh in the model frame, M)``. With ``up='+y'`` the vertices are bit for bit those of
    :func:`~wavediff.models.representation.mesh_io.normalize_mesh`; the box is that of the vertices faces
    use (a stray unreferenced vertex moves nothing)."""
    import trimesh

    from wavediff.models.representation.mesh_io import box_normalization, used_box

    rotation = up_rotation(up)
    faces = np.asarray(mesh.faces)
    turned = _turned(np.asarray(mesh.vertices, dtype=np.float64), up)
    centre, scale = box_normalization(*used_box(turned, faces))
    model = trimesh.Trimesh((turned - centre) * scale, faces, process=False)
    return model, normalization_matrix(rotation, centre, scale)


def cloud_to_model(points: np.ndarray, up: str = "+y") -> tuple[np.ndarray, np.ndarray]:
    """``(points turned to y up, M)`` for a point cloud: the encoder normalises the turned points itself
    (``inputs.normalize_cloud``, the same box and scale), and ``M`` records the whole map."""
    from wavediff.models.representation.mesh_io import box_normalization

    turned = _turned(np.asarray(points, dtype=np.float64), up)
    return turned, normalization_matrix(up_rotation(up), *box_normalization(turned.min(axis=0), turned.max(axis=0)))


def load_in_model_frame(source: str | Path | bytes, file_type: str | None = None, max_faces: int | None = None,
                        up: str = "+y") -> tuple[trimesh.Trimesh, np.ndarray]:
    """``mesh_io.load_mesh`` (the whole scene as a viewer shows it), then :func:`to_model_frame`."""
    from wavediff.models.representation.mesh_io import DEFAULT_MAX_FACES, load_mesh

    up_rotation(up)  # a bad name fails before the file is parsed
    return to_model_frame(load_mesh(source, file_type=file_type, max_faces=max_faces or DEFAULT_MAX_FACES), up)


def to_input_frame(mesh: trimesh.Trimesh, model_from_input: np.ndarray) -> trimesh.Trimesh:
    """A model-frame mesh mapped by ``M⁻¹`` onto the upload (a proper similarity: winding kept); its
    metadata (e.g. the iso level) is kept."""
    import trimesh

    rotation, scale, centre = _parts(model_from_input)
    verts = (np.asarray(mesh.vertices, dtype=np.float64) / scale + centre) @ rotation
    out = trimesh.Trimesh(verts, np.asarray(mesh.faces), process=False)
    out.metadata.update(mesh.metadata)
    return out


def as_rows(matrix: np.ndarray) -> list[list[float]]:
    """The 4×4 as JSON: four rows of four floats (Python's float repr round-trips exactly)."""
    return [[float(v) for v in row] for row in np.asarray(matrix, dtype=np.float64)]
