"""``/v1`` routes: submit jobs (one route per job type), read, stream, cancel, download, list models.

The submit routes live on :data:`submit_router`, which the app mounts twice: under ``/v1`` and, as
aliases of the current version, unversioned (``POST /generate``). The rest is ``/v1`` only.

No ``from __future__ import annotations`` here: the JSON submit routes are built per job type from
the registry, and FastAPI must see each one's body model as a real annotation.
"""

import asyncio
import secrets
import time
from collections.abc import AsyncIterator
from typing import Any, Literal, TypeVar

import redis
from fastapi import APIRouter, Body, Depends, Header, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from wavediff.client.contract import (
    JOB_TYPES,
    UP_OF_AN_IMAGE,
    UPLOAD_JOB_TYPES,
    InvertRequest,
    JobCreated,
    JobInfo,
    JobRequest,
    JobStatus,
    ManipulationRequest,
    ModelList,
    ReconstructRequest,
)
from wavediff.client.errors import (
    BadRequest,
    InvalidRequest,
    JobFinished,
    JobNotFound,
    JobNotReady,
    JobNotSucceeded,
    QueueFull,
    ResultExpired,
    ResultNotFound,
    ValidationFailed,
)
from wavediff.client.formats import MIME_TYPES, UPLOAD_FORMATS
from wavediff.client.recon_inputs import ACCEPTED, check_recon_upload
from wavediff.server.catalog import Catalog
from wavediff.server.deps import load_job, load_view, require_api_key, settings_of, store_of
from wavediff.server.errors import error_response
from wavediff.server.limits import BodyTooLarge
from wavediff.server.ratelimit import rate_limit
from wavediff.server.sources import mesh_file_type, prepare_sources
from wavediff.server.store import JobView
from wavediff.server.views import job_info, job_path
from wavediff.worker.protocol import JobRecord, request_fingerprint

_ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"description": text,
           "content": {"application/json": {"example": {"error": "...", "error_type": kind}}}}
    for code, text, kind in [(400, "A body that is not JSON (or not multipart, for invert)", "bad_request"),
                             (401, "Missing or wrong API key", "unauthorized"),
                             (422, "Invalid request", "validation_error"),
                             (429, "Queue full, or over the client's rate limit (see Retry-After)",
                              "queue_full"),
                             (503, "Redis unavailable", "redis_unavailable")]
}


R = TypeVar("R", bound=JobRequest)

# Replaying a submission with the same key returns the same job; 1-255 visible ASCII characters.
IDEMPOTENCY_KEY = Header(None, min_length=1, max_length=255, pattern=r"^[\x20-\x7e]+$", description=(
    "Makes the submission safe to retry: the same key and body return the same job (409 for another body)."))
_SUBMIT_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"description": "Unknown model (`model_not_found`)",
          "content": {"application/json": {"example": {"error": "...", "error_type": "model_not_found"}}}},
    409: {"description": "The Idempotency-Key was used for another request (`idempotency_conflict`)"},
    413: {"description": "The body is over the upload limit (`payload_too_large`)"},
}

# Mounted at /v1 and unversioned (app.py); one definition, so the aliases can never drift from /v1.
submit_router = APIRouter(dependencies=[Depends(require_api_key), Depends(rate_limit)],
                          responses={**_ERRORS, **_SUBMIT_RESPONSES})
router = APIRouter(prefix="/v1", dependencies=[Depends(require_api_key), Depends(rate_limit)],
                   responses={code: v for code, v in _ERRORS.items() if code in (401, 429, 503)})

# What the job routes answer besides success, per route.
_NO_JOB: dict[int | str, dict[str, Any]] = {
    404: {"description": "No such job: unknown id, or it expired (`job_not_found`)"}}
_RESULT_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"description": "No such job (`job_not_found`), no shape k (`result_not_found`), or a format or shape "
                         "code that was not stored (`result_not_found`)"},
    409: {"description": "The job has not succeeded: still queued or running (`job_not_ready`), or failed or "
                         "canceled (`job_not_succeeded`)"},
    410: {"description": "The job's results expired (`result_expired`)"},
    422: {"description": "Invalid format or k (`validation_error`)"},
}


def view_info(view: JobView) -> JobInfo:
    waiting = view.record.status is JobStatus.queued and bool(view.record.model) and view.ready_workers == 0
    return job_info(view.record, view.queue_position, waiting)


async def with_model(request: Request, options: R) -> R:
    """The options with the model the job runs on (the named one, else the default); 404
    ``model_not_found`` for a model the deployment does not know, 422 ``model_required`` without one."""
    catalog = await Catalog.load(store_of(request), settings_of(request), workers=False)
    return options.model_copy(update={"model": catalog.resolve(options.model)})


async def enqueue(request: Request, job_type: str, options: JobRequest, idempotency_key: str | None,
                  payload: bytes | None = None, extra: dict[str, Any] | None = None) -> JSONResponse:
    """Store the job and put it on its model's stream; 202 with its status URL (the same job on a replay).
    ``options.model`` is resolved (:func:`with_model`); ``idempotency_key`` is checked by
    :data:`IDEMPOTENCY_KEY`."""
    settings = settings_of(request)
    extra = extra or {}
    fingerprint = request_fingerprint(job_type, {**options.model_dump(mode="json"), **extra}, payload)
    params = {**options.finalize().model_dump(mode="json"), **extra}
    assert options.model is not None, "enqueue takes options whose model is resolved"
    try:
        job_id, created = await store_of(request).submit(
            secrets.token_urlsafe(16), job_type, params, model=options.model, job_ttl=settings.job_ttl,
            max_queue=settings.max_queue, payload=payload, idempotency_key=idempotency_key,
            fingerprint=fingerprint)
    except QueueFull as exc:
        exc.headers["Retry-After"] = str(settings.retry_after_s)
        raise
    body = JobCreated(job_id=job_id, status_url=job_path(job_id))
    headers = {"Location": body.status_url}
    if not created:
        headers["Idempotent-Replayed"] = "true"
    return JSONResponse(body.model_dump(mode="json"), status_code=202, headers=headers)


_MANIPULATION_RESPONSES: dict[int | str, dict[str, Any]] = {
    404: {"description": "A handle names no shape (`handle_not_found`), or the model is unknown "
                          "(`model_not_found`)"},
    409: {"description": "A handle's job has not succeeded yet (`handle_not_ready`)"},
    410: {"description": "A handle's result expired (`handle_expired`)"},
    413: {"description": "An inline mesh is over the upload limit"},
    415: {"description": "An inline mesh is not a mesh file"},
    422: {"description": "Invalid request (`validation_error`, `invalid_region`, `handle_without_latent`, "
                          "`handle_model_mismatch`: a handle of another model, `model_required`, `invalid_mesh` / "
                          "`mesh_too_large`: an inline mesh whose structure is inconsistent or too big)"},
}


def _json_submit_route(job_type: str, options_model: type[JobRequest]) -> None:
    required = any(f.is_required() for f in options_model.model_fields.values())
    manipulation = issubclass(options_model, ManipulationRequest)

    # A required body is the model itself (JSON null is refused by the schema too); an optional one may be absent.
    body_type: Any = options_model if required else options_model | None

    async def submit(request: Request,
                     body: body_type = Body(... if required else None),  # a runtime class, for FastAPI
                     idempotency_key: str | None = IDEMPOTENCY_KEY) -> JSONResponse:
        options: JobRequest = await with_model(request, body or options_model())
        payload: bytes | None = None
        if isinstance(options, ManipulationRequest):  # i.e. `manipulation` (options is an `options_model`), narrowed
            assert options.model is not None
            options, payload = await prepare_sources(store_of(request), options,
                                                     settings_of(request).max_upload_bytes, options.model)
        return await enqueue(request, job_type, options, idempotency_key, payload=payload)

    submit.__doc__ = f"Queue a {job_type} job: {options_model.__doc__ or ''}"
    submit_router.add_api_route(f"/{job_type}", submit, methods=["POST"], status_code=202,
                                response_model=JobCreated, summary=f"Submit a {job_type} job",
                                name=f"submit_{job_type}",
                                responses=_MANIPULATION_RESPONSES if manipulation else None)


for _name, _model in JOB_TYPES.items():
    if _name not in UPLOAD_JOB_TYPES:
        _json_submit_route(_name, _model)


def _upload_openapi(options_model: type[JobRequest], what: str) -> dict[str, Any]:
    schema = options_model.model_json_schema()
    schema["properties"] = {"file": {"type": "string", "format": "binary", "minLength": 1, "description": what},
                            **schema.get("properties", {})}
    schema["required"] = ["file"]
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": schema}}}}


async def read_upload(request: Request, options_model: type[R]) -> tuple[R, bytes, str]:
    """``(options, file bytes, file name)`` of a multipart upload job: options from the form fields (strings,
    an empty field or "null" meaning unset), the model resolved, the file within the upload limit (413)
    and not empty (422)."""
    settings = settings_of(request)
    try:
        form = await request.form(max_files=1, max_fields=32)
    except BodyTooLarge:
        raise
    except Exception as exc:  # malformed multipart
        raise BadRequest(f"expected a multipart/form-data upload with a 'file' field ({exc})") from exc
    upload = form.get("file")
    if not isinstance(upload, UploadFile):
        raise RequestValidationError([{"loc": ("body", "file"), "msg": "Field required", "type": "missing"}])
    fields = {k: v for k, v in form.multi_items() if k != "file" and isinstance(v, str) and v not in ("", "null")}
    try:
        options = options_model.model_validate(fields, context={"form": True})  # form fields are strings
    except ValidationError as exc:
        raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in exc.errors()]) from exc
    options = await with_model(request, options)
    data = await upload.read(settings.max_upload_bytes + 1)
    await form.close()
    if len(data) > settings.max_upload_bytes:
        raise BodyTooLarge(settings.max_upload_bytes)
    if not data:
        raise RequestValidationError([{"loc": ("body", "file"), "msg": "the uploaded file is empty",
                                       "type": "too_short"}])
    return options, data, (upload.filename or "upload")[-200:]


@submit_router.post("/invert", status_code=202, response_model=JobCreated,
             openapi_extra=_upload_openapi(InvertRequest, f"mesh file: {', '.join(UPLOAD_FORMATS)}"),
             summary="Submit an invert job (multipart upload)",
             responses={413: {"description": "Upload too large"}, 415: {"description": "Not a mesh file"},
                        422: {"description": "Invalid options (`validation_error`), or a file whose structure is "
                                             "inconsistent (`invalid_mesh`) or declares too many faces "
                                             "(`mesh_too_large`)"}})
async def submit_invert(request: Request, idempotency_key: str | None = IDEMPOTENCY_KEY) -> JSONResponse:
    """Encode an uploaded mesh into the model's latent space and decode it back.

    The format is sniffed from the content, never trusted from the file name or Content-Type.
    """
    options, data, filename = await read_upload(request, InvertRequest)
    file_type = await run_in_threadpool(mesh_file_type, data)  # a 32 MB glTF's JSON must not block the loop
    extra = {"file_type": file_type, "filename": filename, "upload_bytes": len(data)}
    return await enqueue(request, "invert", options, idempotency_key, payload=data, extra=extra)


@submit_router.post("/reconstruct", status_code=202, response_model=JobCreated,
             openapi_extra=_upload_openapi(ReconstructRequest, f"point cloud or image: {ACCEPTED}"),
             summary="Submit a reconstruct job: a shape from a point cloud or one image (multipart upload)",
             responses={413: {"description": "Upload too large"},
                        415: {"description": "Neither a point cloud nor an image"},
                        422: {"description": "Invalid options (`validation_error`); a point cloud with too few "
                                             "or too many points, NaN coordinates or faces, or an image too small "
                                             "(`invalid_input`) or too large (`image_too_large`); a model without "
                                             "an encoder for this input kind (`invalid_request`)"}})
async def submit_reconstruct(request: Request, idempotency_key: str | None = IDEMPOTENCY_KEY) -> JSONResponse:
    """Map a point cloud (PLY with vertices only, .xyz, .pts, .npy) or one image (PNG, JPEG) of a shape onto
    the model's latent space and generate it: a mesh and a shape handle, as invert gives.

    The input is sniffed from its content and read through (every point) before the job is queued.
    """
    options, data, filename = await read_upload(request, ReconstructRequest)
    found = await run_in_threadpool(check_recon_upload, data)
    if found.kind == "image" and options.up != "+y":
        raise ValidationFailed(UP_OF_AN_IMAGE)
    assert options.model is not None
    card = (await store_of(request).model_cards()).get(options.model)
    if card is not None and found.kind not in card.reconstruct:
        have = ", ".join(card.reconstruct) or "none"
        raise InvalidRequest(f"model {options.model!r} cannot reconstruct from "
                             f"{'a point cloud' if found.kind == 'points' else 'an image'} (input kinds: {have})")
    extra = {"input_kind": found.kind, "file_type": found.file_type, "filename": filename, "upload_bytes": len(data)}
    return await enqueue(request, "reconstruct", options, idempotency_key, payload=data, extra=extra)


@router.get("/jobs/{job_id}", response_model=JobInfo, summary="Job status, progress, timings and results",
            responses=_NO_JOB)
async def get_job(request: Request, job_id: str) -> JobInfo:
    return view_info(await load_view(request, job_id))


@router.delete("/jobs/{job_id}", response_model=JobInfo, summary="Cancel a job",
               responses={202: {"description": "Running: it stops at its next step"}, **_NO_JOB,
                          409: {"description": "Already finished (`job_finished`)"}})
async def cancel_job(request: Request, job_id: str) -> JSONResponse:
    """A queued job is canceled at once and never runs (200); a running one stops at its next step (202)."""
    record = await load_job(request, job_id)
    outcome = await store_of(request).cancel(job_id, record.model or "")
    if outcome == "missing":
        raise JobNotFound(f"no job {job_id!r}")
    if outcome not in ("canceled", "canceling"):
        raise JobFinished(f"job {job_id} already {outcome.partition(':')[2]}; nothing to cancel")
    info = view_info(await load_view(request, job_id))
    return JSONResponse(info.model_dump(mode="json"), status_code=200 if outcome == "canceled" else 202)


ResultFormat = Literal["glb", "obj", "ply", "stl", "off"]


async def _finished_record(request: Request, job_id: str, k: int) -> JobRecord:
    record = await load_job(request, job_id)
    if not record.status.finished:
        raise JobNotReady(f"job {job_id} is {record.status.value}; poll {job_path(job_id)} until it succeeds")
    if record.status is not JobStatus.succeeded:
        reason = f": {record.error['error']}" if record.error else ""
        raise JobNotSucceeded(f"job {job_id} {record.status.value}{reason}")
    if not 0 <= k < len(record.results):
        raise ResultNotFound(f"job {job_id} has results 0..{len(record.results) - 1}, not {k}")
    return record


def _expired(record: JobRecord) -> ResultExpired:
    when = f" at {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime(record.results_expire_at))}" \
        if record.results_expire_at else ""
    return ResultExpired(f"the results of job {record.id} expired{when}; submit the job again")


@router.get("/jobs/{job_id}/results/{k}", summary="Download shape k",
            responses={200: {"content": {m: {} for m in MIME_TYPES.values()}}, **_RESULT_ERRORS},
            response_class=Response)
async def get_result(request: Request, job_id: str, k: int,
                     format: ResultFormat | None = Query(None, description="Default: the job's format")
                     ) -> Response:
    record = await _finished_record(request, job_id, k)
    fmt = format or str(record.params.get("format", "glb"))
    exists, data = await store_of(request).result_file(job_id, k, fmt)
    if not exists:
        raise _expired(record)
    if data is None:
        stored = record.results[k].get("formats", [])
        raise ResultNotFound(f"format {fmt!r} was not stored for this job; available: {', '.join(stored)}. A job's "
                             f"own format is always stored: submit it with \"format\": \"{fmt}\" (workers store "
                             "other formats only as their --formats and the result size cap allow)")
    return Response(data, media_type=MIME_TYPES[fmt],
                    headers={"Content-Disposition": f'attachment; filename="{job_id}_{k}.{fmt}"'})


@router.get("/jobs/{job_id}/result", summary="Download the first shape", response_class=Response,
            responses={200: {"content": {m: {} for m in MIME_TYPES.values()}}, **_RESULT_ERRORS})
async def get_first_result(request: Request, job_id: str,
                           format: ResultFormat | None = Query(None)) -> Response:
    return await get_result(request, job_id, 0, format)


@router.get("/jobs/{job_id}/results/{k}/latent", summary="Shape code of shape k (.npz: z, offset)",
            response_class=Response, responses={200: {"content": {"application/octet-stream": {}}}, **_RESULT_ERRORS})
async def get_latent(request: Request, job_id: str, k: int) -> Response:
    record = await _finished_record(request, job_id, k)
    exists, data = await store_of(request).result_file(job_id, k, "latent")
    if not exists:
        raise _expired(record)
    if data is None:
        raise ResultNotFound(f"job {job_id} stored no shape code for shape {k}")
    return Response(data, media_type="application/octet-stream",
                    headers={"Content-Disposition": f'attachment; filename="{job_id}_{k}_code.npz"'})


def _sse(event: str, data: str, event_id: int | None = None) -> bytes:
    head = f"id: {event_id}\n" if event_id is not None else ""
    return f"{head}event: {event}\ndata: {data}\n\n".encode()


@router.get("/jobs/{job_id}/events", summary="Server-Sent Events: the job on every change",
            response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "`progress` events carry the JobInfo; `done` is the last."},
                       **_NO_JOB})
async def job_events(request: Request, job_id: str) -> StreamingResponse:
    """The job's current state first, whenever the client connects (a snapshot: a job that already
    finished sends one ``done`` event), then one ``progress`` event per change, until ``done``.

    Changes faster than the API polls Redis (``sse_poll_s``) are coalesced: the latest state always
    arrives, a step in between may not. The history is not lost to a late or slow subscriber: every
    event's ``stages`` lists each stage the job passed through with its last step. Event ids are the
    job's version; a reconnect with ``Last-Event-ID`` resumes after it (the final ``done`` is always sent).
    """
    await load_job(request, job_id)
    settings, store = settings_of(request), store_of(request)
    resume = request.headers.get("last-event-id", "")

    async def stream() -> AsyncIterator[bytes]:
        seen, last_send = int(resume) if resume.isdigit() else -1, time.monotonic()
        yield b"retry: 1000\n\n"
        while not await request.is_disconnected() and not request.app.state.stopping:
            try:
                record = await store.get(job_id)
                # the queue position and workers too, only when there is a change to send
                changed = record is not None and (record.version != seen or record.status.finished)
                view = await store.view(job_id) if changed else None
            except redis.RedisError as exc:  # Redis went away mid-stream: say so, end cleanly
                yield _sse("error", bytes(error_response(503, "redis_unavailable", str(exc)).body).decode())
                return
            if record is None:
                yield _sse("error", '{"error": "the job expired", "error_type": "job_not_found"}')
                return
            if view is not None:
                record = view.record
                seen = record.version
                data = view_info(view).model_dump_json()
                yield _sse("done" if record.status.finished else "progress", data, record.version)
                last_send = time.monotonic()
                if record.status.finished:
                    return
            elif time.monotonic() - last_send > settings.sse_keepalive_s:
                yield b": keep-alive\n\n"
                last_send = time.monotonic()
            await asyncio.sleep(settings.sse_poll_s)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.get("/models", response_model=ModelList, summary="Models of this deployment, with their live workers")
async def list_models(request: Request) -> ModelList:
    """Every model a worker has announced, with its card, even while none serves it (``workers: 0``)."""
    return (await Catalog.load(store_of(request), settings_of(request))).listing()
