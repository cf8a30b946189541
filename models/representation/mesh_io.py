"""Mesh loading, validation, normalisation and export.

Normalisation follows the authors' convention: centre on the bounding-box centre and scale by
0.9·2/(longest extent), so the longest side spans [-0.9, 0.9] of the [-1, 1] sampling frame.
"""

from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np
import trimesh

from wavediff.client.errors import InvalidMesh as ContractInvalidMesh
from wavediff.client.errors import MeshTooLarge as ContractMeshTooLarge
from wavediff.client.errors import PointCloudUpload as ContractPointCloud
from wavediff.client.formats import EXPORT_FORMATS, MIME_TYPES, sniff_format
from wavediff.client.mesh_check import ACCEPTED, DEFAULT_MAX_FACES, FOR_POINTS, check_mesh_file, unrecognised_message
from wavediff.models.errors import InvalidMesh, MeshTooLarge, PointCloudUpload

log = logging.getLogger(__name__)

# Where a point cloud sent to /v1/invert belongs (as /v1/reconstruct points meshes to /v1/invert).
VERTICES_PER_FACE = 3  # the vertex limit is this many per face of the face limit: more are never referenced


def _to_single_mesh(loaded: object) -> trimesh.Trimesh:
    if isinstance(loaded, trimesh.Scene):
        # dump() applies every node transform; the triangle geometries are then merged.
        dumped = loaded.dump() if loaded.geometry else []
        meshes = [g for g in dumped if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not meshes:
            raise InvalidMesh(f"the file holds no triangle geometry (a point cloud or an empty scene); {FOR_POINTS}")
        return trimesh.util.concatenate(meshes)
    if isinstance(loaded, trimesh.Trimesh):
        return loaded
    if isinstance(loaded, trimesh.PointCloud):
        raise PointCloudUpload(f"the file holds a point cloud ({len(loaded.vertices):,} points and no faces), not a "
                               f"triangle mesh; {FOR_POINTS}")
    raise InvalidMesh(f"the file holds {type(loaded).__name__} with no faces, not a triangle mesh")


def load_mesh(
    source: str | Path | bytes, file_type: str | None = None, max_faces: int = DEFAULT_MAX_FACES
) -> trimesh.Trimesh:
    """Read any format trimesh reads (scenes merged, node transforms applied) and validate it.

    Bytes are checked structurally first (:func:`check_mesh_file`), so a lying header is refused before
    a parser allocates what it claims. Raises :class:`InvalidMesh` (or :class:`MeshTooLarge`) with a
    message a user can act on; the parser's own exception goes to the log, not into the message.
    """
    try:
        if isinstance(source, bytes | bytearray):
            data = bytes(source)
            file_type = file_type or sniff_format(data)
            if file_type is None:
                raise InvalidMesh(unrecognised_message(data))
            _check_structure(data, file_type, max_faces)
            loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False, force=None)
        else:
            path = Path(source)
            if not path.is_file():
                raise InvalidMesh(f"no such file: {path}")
            loaded = trimesh.load(str(path), file_type=file_type, process=False)
    except InvalidMesh:
        raise
    except MemoryError:
        raise  # the worker's memory guard reports it
    except Exception as exc:  # trimesh raises many unrelated types on malformed files
        log.info("mesh parser failed: %s: %s", type(exc).__name__, exc)
        kind = (file_type or Path(str(source)).suffix.lstrip(".") or "mesh").upper()
        if _index_error(exc):
            raise InvalidMesh(f"the {kind} file has a face that refers to a vertex it does not have (an index past "
                              f"the end of its vertex list): the file is damaged or was cut short") from exc
        raise InvalidMesh(f"the file could not be read as {kind}: it is damaged, truncated, or uses a part of "
                          f"the format that is not supported; {ACCEPTED}") from exc
    mesh = _to_single_mesh(loaded)
    validate_mesh(mesh, max_faces=max_faces)
    return mesh


def _index_error(exc: Exception) -> bool:
    """Whether a parser failed on a face index out of range (the OBJ reader indexes with it: IndexError; the OFF
    reader checks it: ValueError naming the index)."""
    return isinstance(exc, IndexError) or (isinstance(exc, ValueError) and "index" in str(exc).lower())


def _check_structure(data: bytes, file_type: str, max_faces: int) -> None:
    """:func:`check_mesh_file`, raising this package's error classes (same wire ``error_type``)."""
    try:
        check_mesh_file(data, file_type, max_faces)
    except ContractMeshTooLarge as exc:
        raise MeshTooLarge(exc.message) from None
    except ContractPointCloud as exc:
        raise PointCloudUpload(exc.message) from None
    except ContractInvalidMesh as exc:
        raise InvalidMesh(exc.message) from None


def validate_mesh(mesh: trimesh.Trimesh, max_faces: int = DEFAULT_MAX_FACES) -> None:
    """Reject what cannot be a solid, with a reason a person can act on: no faces, too many faces or vertices,
    faces that refer to missing vertices, non-finite coordinates, zero extent, zero area. Some zero-area or
    repeated faces among real ones are fine (the TSDF measures them as edges; a repeat adds nothing)."""
    faces = np.asarray(mesh.faces)
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    if faces.ndim != 2 or len(faces) == 0:
        raise InvalidMesh(f"the mesh has no faces: a point cloud or an empty file cannot be a solid; {FOR_POINTS}")
    if len(faces) > max_faces:
        raise MeshTooLarge(f"the mesh has {len(faces):,} faces, over the limit of {max_faces:,}; simplify it "
                           "(e.g. a decimate modifier) and upload it again")
    most = VERTICES_PER_FACE * max_faces
    if len(verts) > most:
        raise MeshTooLarge(f"the mesh has {len(verts):,} vertices, over the limit of {most:,} ({VERTICES_PER_FACE} "
                           f"per face of the {max_faces:,}-face limit); remove unused vertices or simplify it and "
                           "upload it again")
    if len(verts) == 0 or faces.max() >= len(verts) or faces.min() < 0:
        bad = int(faces.max()) if len(verts) == 0 or faces.max() >= len(verts) else int(faces.min())
        raise InvalidMesh(f"a face of the mesh refers to vertex {bad:,}, but the mesh has {len(verts):,} vertices "
                          f"(numbered 0 to {max(len(verts) - 1, 0):,}): the file is damaged or was cut short")
    finite = np.isfinite(verts).all(axis=1)
    if not finite.all():
        n = int((~finite).sum())
        raise InvalidMesh(f"{n:,} of the mesh's {len(verts):,} vertices {'has' if n == 1 else 'have'} a NaN or "
                          "infinite coordinate; every coordinate must be a finite number")
    used = verts[np.unique(faces)]
    extent = used.max(axis=0) - used.min(axis=0)
    if not extent.max() > 1e-12:
        raise InvalidMesh("the mesh has zero extent: all its vertices lie at one point, so there is no shape")
    tri = verts[faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    if not area > 0:
        raise InvalidMesh("the mesh has zero surface area: every face is degenerate (its corners coincide or lie "
                          "on one line), so there is no surface to make a shape of")


def box_normalization(lo: np.ndarray, hi: np.ndarray, half_extent: float = 0.9) -> tuple[np.ndarray, float]:
    """``(centre, scale)`` that take the box ``[lo, hi]`` to its centre at 0 and its longest side to
    ``[-half_extent, half_extent]``: ``x_normalised = (x - centre) * scale``. The one definition of the
    normalisation, for meshes here and for an upload's recorded 4×4 (``frame``)."""
    return (lo + hi) / 2.0, 2.0 * half_extent / float((hi - lo).max())


def used_box(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bounding box of the vertices the faces use (a stray unreferenced vertex moves nothing)."""
    used = verts[np.unique(faces)]
    return used.min(axis=0), used.max(axis=0)


def normalize_mesh(mesh: trimesh.Trimesh, half_extent: float = 0.9) -> trimesh.Trimesh:
    """Centre on the bounding-box centre; scale so the longest side spans [-half_extent, half_extent]."""
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    centre, scale = box_normalization(*used_box(verts, faces), half_extent)
    return trimesh.Trimesh((verts - centre) * scale, faces, process=False)


def load_normalized(source: str | Path | bytes, file_type: str | None = None,
                    max_faces: int = DEFAULT_MAX_FACES) -> trimesh.Trimesh:
    """``load_mesh`` then ``normalize_mesh``: the first arrow of the data flow."""
    return normalize_mesh(load_mesh(source, file_type=file_type, max_faces=max_faces))


def mime_type(fmt: str) -> str:
    return MIME_TYPES[fmt]


def export_mesh(mesh: trimesh.Trimesh, fmt: str = "glb") -> bytes:
    """Serialise to GLB (default), OBJ, PLY, STL or OFF bytes."""
    fmt = fmt.lower()
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unsupported export format {fmt!r}; choose one of {EXPORT_FORMATS}")
    out = mesh.export(file_type=fmt)
    return out.encode() if isinstance(out, str) else bytes(out)
