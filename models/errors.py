"""Typed errors of the numerical core.

Each class carries a stable ``error_type`` string: the worker stores it on a failed job, the server
maps it to an HTTP status and the client raises the matching exception class.
"""

from __future__ import annotations


class WavediffError(Exception):
    """Base class; ``error_type`` is part of the public wire contract."""

    error_type = "wavediff_error"


class InvalidMesh(WavediffError):
    """The input cannot be read as a solid surface (no faces, NaN/Inf, zero extent, ...)."""

    error_type = "invalid_mesh"


class MeshTooLarge(InvalidMesh):
    """More faces than the configured limit, or more vertices than 3 per face of it."""

    error_type = "mesh_too_large"


class PointCloudUpload(InvalidMesh):
    """Points and no faces where a mesh is due (``/v1/reconstruct`` takes point clouds)."""

    error_type = "point_cloud"


class EmptySurface(WavediffError):
    """A volume has no zero level set, so there is no mesh to extract."""

    error_type = "empty_surface"


class InvalidRegion(WavediffError):
    """A manipulation region is empty or lies outside the normalised frame."""

    error_type = "invalid_region"


class ModelNotFound(WavediffError):
    """A checkpoint folder is missing or incomplete."""

    error_type = "model_not_found"


class InvalidCheckpoint(ModelNotFound):
    """A weights file that cannot be read safely or does not match its architecture (``import-nwd``)."""


class Canceled(WavediffError):
    """The progress callback asked to stop."""

    error_type = "canceled"


class InvalidRequest(WavediffError):
    """Options that the model or algorithm cannot honour (e.g. a sampler a job type does not support)."""

    error_type = "invalid_request"


class InvalidInput(WavediffError):
    """A reconstruction input (point cloud or image) the encoders cannot use (e.g. an image of plain background)."""

    error_type = "invalid_input"
