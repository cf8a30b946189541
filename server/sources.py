"""Manipulation sources at submission time, so that a bad source is a 4xx now rather than a failed job later.

Handles are checked against the stored results (404 / 409 / 410 / 422), and against the job's model: a
shape code lives in its own model's latent space (422 ``handle_model_mismatch``). Inline meshes are decoded,
bounded by the upload limit (413) and sniffed (415), then moved out of the job's params into its input
blob (the one an invert upload uses): job hashes, status polls and SSE events stay small, and the blob
is deleted when the job ends.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import time

from starlette.concurrency import run_in_threadpool

from wavediff.client.contract import (
    HandleSource,
    JobStatus,
    ManipulationRequest,
    MeshSource,
    StoredMeshSource,
    UploadRef,
    parse_handle,
)
from wavediff.client.errors import (
    BadRequest,
    HandleExpired,
    HandleModelMismatch,
    HandleNotFound,
    HandleNotReady,
    HandleWithoutLatent,
    UnsupportedMediaType,
    ValidationFailed,
)
from wavediff.client.formats import sniff_format
from wavediff.client.mesh_check import check_mesh_file, unrecognised_message
from wavediff.server.limits import BodyTooLarge
from wavediff.server.store import AsyncJobStore

MAX_MESH_SOURCES = 2  # sources per job (a, b)


def base64_size(n_bytes: int) -> int:
    """Characters of the base64 text of ``n_bytes`` bytes (4 per 3, padded)."""
    return 4 * -(-n_bytes // 3)


def json_body_limit(max_upload_bytes: int) -> int:
    """Largest manipulation body worth reading: two inline meshes at the upload limit, base64-encoded."""
    return MAX_MESH_SOURCES * base64_size(max_upload_bytes)


async def check_handle(store: AsyncJobStore, handle: str, model: str) -> None:
    """Raise the error a client can act on unless ``handle`` names a stored latent of ``model`` right now."""
    job_id, k = parse_handle(handle)
    record = await store.get(job_id)
    if record is None:
        raise HandleNotFound(f"no shape {handle!r}: unknown job, or the job expired")
    if record.model is not None and record.model != model:
        raise HandleModelMismatch(f"shape {handle} is a shape of model {record.model!r}, and this job runs on "
                                  f"{model!r}: a shape code fits only its own model")
    if not record.status.finished:
        raise HandleNotReady(f"job {job_id} is {record.status.value}; use its handles once it has succeeded")
    if record.status is not JobStatus.succeeded:
        raise HandleNotFound(f"job {job_id} {record.status.value}, so it has no shape {k}")
    if not 0 <= k < len(record.results):
        raise HandleNotFound(f"job {job_id} has shapes 0..{len(record.results) - 1}, not {k}")
    if not record.results[k].get("latent"):
        raise HandleWithoutLatent(f"shape {handle} has no latent code (its model has no encoder)")
    if not await store.has_latent(job_id, k):
        when = record.results_expire_at
        at = f" at {time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime(when))}" if when else ""
        raise HandleExpired(f"shape {handle} expired{at} with its job's results; submit that job again")


def decode_mesh(text: str, name: str, max_bytes: int) -> tuple[bytes, str]:
    """Base64 text -> ``(bytes, sniffed file type)``; whitespace (line-wrapped base64) is ignored."""
    compact = "".join(text.split())
    if len(compact) > base64_size(max_bytes):
        raise BodyTooLarge(max_bytes)
    try:
        data = base64.b64decode(compact, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise ValidationFailed(f"body.{name}.mesh: not valid base64 ({exc})") from exc
    if len(data) > max_bytes:
        raise BodyTooLarge(max_bytes)
    if not data:
        raise BadRequest(f"source {name!r}: the mesh is empty")
    return data, mesh_file_type(data, prefix=f"source {name!r}: ")


def mesh_file_type(data: bytes, prefix: str = "") -> str:
    """The sniffed type of an uploaded mesh, once its structure has passed :func:`check_mesh_file`:
    415 for what is no mesh, 413/422 for a file whose header lies or declares too much. Up to a second
    for a large glTF's JSON, so callers run it in a thread."""
    file_type = sniff_format(data)
    if file_type is None:
        raise UnsupportedMediaType(unrecognised_message(data, prefix=prefix))
    check_mesh_file(data, file_type)
    return file_type


async def prepare_sources(store: AsyncJobStore, options: ManipulationRequest, max_upload_bytes: int, model: str
                          ) -> tuple[ManipulationRequest, bytes | None]:
    """Validate every source for a job on ``model``; returns the options to store (meshes as blob
    references) and the blob."""
    blob = bytearray()
    refs: dict[str, UploadRef] = {}  # sha256 -> where those bytes already are (a == b stores them once)
    updates: dict[str, StoredMeshSource] = {}
    for name, source in options.sources().items():
        if isinstance(source, HandleSource):
            await check_handle(store, source.handle, model)
        elif isinstance(source, MeshSource):
            data, file_type = await run_in_threadpool(decode_mesh, source.mesh, name, max_upload_bytes)
            digest = hashlib.sha256(data).hexdigest()
            if digest not in refs:
                refs[digest] = UploadRef(offset=len(blob), size=len(data), file_type=file_type)
                blob += data
            updates[name] = StoredMeshSource(upload=refs[digest], refine_steps=source.refine_steps,
                                             refine_target=source.refine_target, up=source.up)
        elif isinstance(source, StoredMeshSource):
            raise ValidationFailed(f"body.{name}: 'upload' sources are written by the API; send "
                                   '{"mesh": "<base64>"} instead')
    return options.model_copy(update=updates), bytes(blob) or None
