"""One exception class per wire ``error_type``; the API raises them, the SDK re-raises them.

The same classes describe HTTP errors (``status_code`` set) and the error of a failed job (the SDK
raises it from ``Job.wait``), so a caller catches ``InvalidMesh`` whichever way it arrives.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

if TYPE_CHECKING:  # pragma: no cover
    from wavediff.client.contract import JobInfo


class WavediffAPIError(Exception):
    """Base class. ``error_type`` is the stable machine-readable name; ``str(exc)`` the message."""

    error_type: str = "wavediff_error"  # per class; an instance keeps a name this SDK does not know
    status: ClassVar[int] = 500  # HTTP status the API answers with when it raises this class
    job: JobInfo  # set only on the error of a finished job, raised by the SDK's ``Job.wait``

    def __init__(
        self,
        message: str,
        *,
        error_type: str | None = None,
        status_code: int | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        if error_type is not None and error_type != self.error_type:
            self.error_type = error_type  # unknown to this SDK: keep its name
        self.status_code = status_code if status_code is not None else self.status
        self.headers = headers or {}

    def to_body(self) -> dict[str, str]:
        return {"error": self.message, "error_type": self.error_type}


ERROR_CLASSES: dict[str, type[WavediffAPIError]] = {}
_E = TypeVar("_E", bound=type[WavediffAPIError])


def _register(cls: _E) -> _E:
    ERROR_CLASSES[cls.error_type] = cls
    return cls


# --- request errors (HTTP) ---------------------------------------------------------------------------

@_register
class BadRequest(WavediffAPIError):
    """Malformed request outside schema validation (e.g. an empty upload)."""

    error_type = "bad_request"
    status = 400


@_register
class Unauthorized(WavediffAPIError):
    """Missing or wrong API key."""

    error_type = "unauthorized"
    status = 401


@_register
class NotFound(WavediffAPIError):
    """Unknown route."""

    error_type = "not_found"
    status = 404


@_register
class JobNotFound(NotFound):
    """Unknown job id, or the job outlived its TTL."""

    error_type = "job_not_found"
    status = 404


@_register
class ResultNotFound(NotFound):
    """No such shape index or stored format."""

    error_type = "result_not_found"
    status = 404


@_register
class HandleNotFound(NotFound):
    """No such shape handle: unknown job, a job that ended without results, or an index it lacks."""

    error_type = "handle_not_found"
    status = 404


@_register
class ModelNotFound(NotFound):
    """No such model: a job named a model the deployment does not know (HTTP 404), or a worker's
    checkpoint folder is missing or incomplete (the worker exits with it)."""

    error_type = "model_not_found"
    status = 404


@_register
class MethodNotAllowed(WavediffAPIError):
    """The route exists but not with this method."""

    error_type = "method_not_allowed"
    status = 405


@_register
class Conflict(WavediffAPIError):
    """The job is in the wrong state for this request."""

    error_type = "conflict"
    status = 409


@_register
class JobNotReady(Conflict):
    """The job has not finished yet."""

    error_type = "job_not_ready"
    status = 409


@_register
class JobNotSucceeded(Conflict):
    """The job failed or was canceled: it has no result."""

    error_type = "job_not_succeeded"
    status = 409


@_register
class JobFinished(Conflict):
    """A finished job cannot be canceled."""

    error_type = "job_finished"
    status = 409


@_register
class IdempotencyConflict(Conflict):
    """The Idempotency-Key was used for another request."""

    error_type = "idempotency_conflict"
    status = 409


@_register
class ResultExpired(WavediffAPIError):
    """The job's results outlived their TTL."""

    error_type = "result_expired"
    status = 410


@_register
class HandleNotReady(Conflict):
    """The handle's job has not succeeded yet: wait for it, then submit."""

    error_type = "handle_not_ready"
    status = 409


@_register
class HandleExpired(ResultExpired):
    """The handle's result (its latent) outlived the result TTL, at submission or before the job ran."""

    error_type = "handle_expired"
    status = 410


@_register
class HandleWithoutLatent(WavediffAPIError):
    """The handle's result has no latent code (its model has no encoder), so it cannot be a source."""

    error_type = "handle_without_latent"
    status = 422


@_register
class HandleModelMismatch(WavediffAPIError):
    """The handle's shape was made by another model than the job's: a shape code fits only its own model."""

    error_type = "handle_model_mismatch"
    status = 422


@_register
class PayloadTooLarge(WavediffAPIError):
    """The upload is over the configured size limit."""

    error_type = "payload_too_large"
    status = 413


@_register
class UnsupportedMediaType(WavediffAPIError):
    """The upload is none of OBJ, OFF, PLY, STL, GLB, glTF."""

    error_type = "unsupported_media_type"
    status = 415


@_register
class ValidationFailed(WavediffAPIError):
    """A field is missing, malformed or out of bounds."""

    error_type = "validation_error"
    status = 422


@_register
class ModelRequired(ValidationFailed):
    """The deployment serves several models and has no default: the job must name its ``model``."""

    error_type = "model_required"
    status = 422


@_register
class QueueFull(WavediffAPIError):
    """The bounded queue is full; retry after ``retry_after`` seconds."""

    error_type = "queue_full"
    status = 429

    @property
    def retry_after(self) -> float:
        """Seconds the API asked to wait (its ``Retry-After`` header)."""
        try:
            return float(self.headers.get("retry-after", self.headers.get("Retry-After", 1)))
        except ValueError:
            return 1.0


@_register
class RateLimited(QueueFull):
    """Over this client's request rate; retry after ``retry_after`` seconds."""

    error_type = "rate_limited"
    status = 429


@_register
class InternalError(WavediffAPIError):
    """A bug: please report it."""

    error_type = "internal_error"
    status = 500


@_register
class ServiceUnavailable(WavediffAPIError):
    """The service cannot take requests right now."""

    error_type = "service_unavailable"
    status = 503


@_register
class RedisUnavailable(ServiceUnavailable):
    """The API cannot reach its Redis."""

    error_type = "redis_unavailable"
    status = 503


@_register
class NotReady(ServiceUnavailable):
    """No live worker has its model loaded."""

    error_type = "not_ready"
    status = 503


# --- SDK-side ----------------------------------------------------------------------------------------

@_register
class ConnectionFailed(ServiceUnavailable):
    """The SDK could not reach the API."""

    error_type = "connection_error"
    status = 503


@_register
class WaitTimeout(WavediffAPIError):
    """``Job.wait`` gave up before the job finished."""

    error_type = "wait_timeout"
    status = 408


# --- job errors: stored on a failed job; these mirror models.errors --------------------------

@_register
class InvalidMesh(WavediffAPIError):
    """The uploaded file cannot be read as a solid surface."""

    error_type = "invalid_mesh"
    status = 422


@_register
class MeshTooLarge(InvalidMesh):
    """The mesh has more faces than the limit, or more vertices than 3 per face of it (more are never
    referenced)."""

    error_type = "mesh_too_large"
    status = 422


@_register
class PointCloudUpload(InvalidMesh):
    """The upload holds points and no faces: a point cloud, which ``/v1/reconstruct`` takes."""

    error_type = "point_cloud"
    status = 422


@_register
class MeshTooComplex(InvalidMesh):
    """Converting the mesh needed more than the worker's time or memory budget for one upload."""

    error_type = "mesh_too_complex"
    status = 422


@_register
class InvalidInput(WavediffAPIError):
    """A reconstruction upload (point cloud or image) that cannot be used: too few points, NaN, no object..."""

    error_type = "invalid_input"
    status = 422


@_register
class ImageTooLarge(InvalidInput):
    """An image with more pixels (or a longer side) than the limit."""

    error_type = "image_too_large"
    status = 422


@_register
class JobTimeout(WavediffAPIError):
    """The job ran past the worker's wall-clock limit per job."""

    error_type = "job_timeout"
    status = 504


@_register
class EmptySurface(WavediffAPIError):
    """The sampled volume has no surface to extract."""

    error_type = "empty_surface"
    status = 422


@_register
class InvalidRequest(WavediffAPIError):
    """Options the model or algorithm cannot honour (e.g. a sampler a job type does not support)."""

    error_type = "invalid_request"
    status = 422


@_register
class InvalidRegion(WavediffAPIError):
    """A manipulation region is malformed, empty, outside the frame [-1, 1]³ or covers no coarse voxel."""

    error_type = "invalid_region"
    status = 422


@_register
class JobCanceled(WavediffAPIError):
    """The job was canceled."""

    error_type = "canceled"
    status = 409


@_register
class WorkerLost(WavediffAPIError):
    """The job's worker died on every delivery (dead letter)."""

    error_type = "worker_lost"
    status = 500


@_register
class ResultTooLarge(WavediffAPIError):
    """The result is over the result store's size cap."""

    error_type = "result_too_large"
    status = 507


def error_from_body(body: Any, status_code: int | None = None, headers: dict[str, str] | None = None
                    ) -> WavediffAPIError:
    """Build the exception for an error body ``{"error", "error_type"}`` (or anything else)."""
    if isinstance(body, dict) and isinstance(body.get("error_type"), str):
        error_type, message = body["error_type"], str(body.get("error", ""))
    else:
        error_type, message = "wavediff_error", str(body)[:500]
    cls = ERROR_CLASSES.get(error_type, WavediffAPIError)
    return cls(message, error_type=error_type, status_code=status_code, headers=headers)
