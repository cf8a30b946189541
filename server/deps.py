"""The API's shared request dependencies: settings, the job store, the API key, the job lookup.

Route modules import these and never each other.
"""

from __future__ import annotations

import re
import secrets

from fastapi import Header, Request

from wavediff.client.errors import JobNotFound, Unauthorized
from wavediff.server.settings import ServerSettings
from wavediff.server.store import AsyncJobStore, JobView
from wavediff.worker.protocol import JobRecord

_JOB_ID = re.compile(r"[A-Za-z0-9_-]{8,64}")


def settings_of(request: Request) -> ServerSettings:
    return request.app.state.settings


def store_of(request: Request) -> AsyncJobStore:
    return request.app.state.store


async def require_api_key(request: Request,
                          authorization: str | None = Header(None, include_in_schema=False)) -> None:
    """Bearer auth on every /v1 route when an API key is configured (constant-time comparison). ``async``
    although it never awaits: FastAPI runs a plain ``def`` dependency in its thread pool, a thread hand-off
    on every request for a few microseconds of work."""
    expected = settings_of(request).api_key
    if not expected:
        return
    scheme, _, token = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not secrets.compare_digest(token.strip().encode(), expected.encode()):
        raise Unauthorized("missing or wrong API key: send 'Authorization: Bearer <key>'",
                           headers={"WWW-Authenticate": "Bearer"})


async def load_job(request: Request, job_id: str) -> JobRecord:
    record = await store_of(request).get(job_id) if _JOB_ID.fullmatch(job_id) else None
    if record is None:
        raise _not_found(request, job_id)
    return record


async def load_view(request: Request, job_id: str) -> JobView:
    """The job as its status shows it (:meth:`AsyncJobStore.view`), or 404 as :func:`load_job`."""
    view = await store_of(request).view(job_id) if _JOB_ID.fullmatch(job_id) else None
    if view is None:
        raise _not_found(request, job_id)
    return view


def _not_found(request: Request, job_id: str) -> JobNotFound:
    ttl = settings_of(request).job_ttl
    return JobNotFound(f"no job {job_id!r}: unknown id, or it expired (jobs are kept {ttl} s)")
