"""The FastAPI application: routes, error handlers, upload limit, optional CORS, the Redis client.

Never imports the numerical core (or torch): jobs are stored in Redis and run by workers.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import redis.asyncio as aioredis
from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from wavediff.client.contract import API_VERSION, MANIPULATION_JOB_TYPES, UPLOAD_JOB_TYPES
from wavediff.server import ops, routes, ui
from wavediff.server.errors import install_error_handlers
from wavediff.server.limits import BodySizeLimit
from wavediff.server.settings import ServerSettings
from wavediff.server.sources import json_body_limit
from wavediff.server.store import AsyncJobStore
from wavediff.worker.protocol import Keys

_MULTIPART_SLACK = 64 * 1024  # form fields and boundaries around the file itself


def create_app(settings: ServerSettings | None = None) -> FastAPI:
    settings = settings or ServerSettings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Connections are opened lazily: the API starts (and answers 503s) while Redis is down.
        client = aioredis.Redis.from_url(settings.redis_url, socket_connect_timeout=settings.redis_timeout_s,
                                         socket_timeout=settings.redis_timeout_s, health_check_interval=15,
                                         **settings.redis_options())
        app.state.store = AsyncJobStore(client, Keys(settings.namespace))
        try:
            yield
        finally:
            await client.aclose()

    app = FastAPI(title="wavediff", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Neural Wavelet-domain Diffusion 3D shape generation, served. Jobs are queued "
                              "(202 + status URL); poll or stream their progress, then download the meshes.")
    app.state.settings = settings
    app.state.stopping = False  # set on a stop signal (cli.serve): event streams end, clients poll instead
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, limits=[
        (_submit_paths(sorted(UPLOAD_JOB_TYPES)), settings.max_upload_bytes + _MULTIPART_SLACK),
        (_submit_paths(sorted(MANIPULATION_JOB_TYPES)), json_body_limit(settings.max_upload_bytes) + _MULTIPART_SLACK),
    ], idle_timeout=settings.body_idle_timeout_s)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Authorization", "Content-Type", "Idempotency-Key"],
                           expose_headers=["Location", "Retry-After", "Idempotent-Replayed"])
    app.include_router(routes.submit_router, prefix=f"/{API_VERSION}", tags=["jobs"])
    # The same submit routes unversioned, as aliases of the current version (POST /generate).
    app.include_router(routes.submit_router, tags=[f"jobs (unversioned aliases of /{API_VERSION})"])
    app.include_router(routes.router, tags=["jobs"])
    app.include_router(ops.router)
    ui.install_ui(app)  # / (the browser UI) and /docs, from local files
    return app


def _submit_paths(job_types: list[str]) -> tuple[str, ...]:
    """Both paths of each submit route (``/v1/invert`` and its alias ``/invert``), for a body limit."""
    return tuple(path for name in job_types for path in (f"/{API_VERSION}/{name}", f"/{name}"))
