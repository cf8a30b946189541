"""Every error the API answers is ``{"error": ..., "error_type": ...}``: ours, FastAPI's validation
errors, Starlette's 404/405 for unknown routes, Redis outages (503) and bugs (500)."""

from __future__ import annotations

import logging
import re
from typing import Any

import redis
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from wavediff.client.errors import WavediffAPIError
from wavediff.worker.protocol import redis_setup_problem

log = logging.getLogger("wavediff.server")

_HTTP_ERROR_TYPES = {
    400: "bad_request",
    401: "unauthorized",
    404: "not_found",
    405: "method_not_allowed",
    408: "request_timeout",
    413: "payload_too_large",
    415: "unsupported_media_type",
    422: "validation_error",
    429: "queue_full",
    503: "service_unavailable",
}


def error_response(status: int, error_type: str, message: str, headers: dict[str, str] | None = None
                   ) -> JSONResponse:
    return JSONResponse({"error": message, "error_type": error_type}, status_code=status, headers=headers)


def _location(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join(str(part) for part in loc) or "request"


def validation_message(errors: list[dict[str, Any]]) -> str:
    """One readable line per problem, e.g. ``body.steps: Input should be less than or equal to 1000``."""
    return "; ".join(f"{_location(e.get('loc', ()))}: {e.get('msg', 'invalid')}" for e in errors[:10])


async def _api_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, WavediffAPIError)
    return error_response(exc.status_code, exc.error_type, exc.message, exc.headers or None)


def allowed_methods(request: Request) -> list[str]:
    """Every method the API documents at this path. Starlette's 405 names only the first matching route's
    (``GET`` for ``/v1/jobs/{id}``, whose ``DELETE`` is another route); the schema knows them all."""
    methods: set[str] = set()
    for template, operations in request.app.openapi().get("paths", {}).items():
        literals = re.split(r"\{[^}]*\}", template)  # /v1/jobs/{job_id} -> "/v1/jobs/", ""
        if re.fullmatch("[^/]+".join(re.escape(part) for part in literals), request.url.path):
            methods |= {m.upper() for m in operations if m in _HTTP_METHODS}
    return sorted(methods)


_HTTP_METHODS = {"get", "put", "post", "delete", "options", "head", "patch", "trace"}


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    error_type = _HTTP_ERROR_TYPES.get(exc.status_code, "http_error")
    message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    headers = dict(exc.headers or {})
    if exc.status_code == 404 and message == "Not Found":
        message = "no such route; see /docs for the API"
    if exc.status_code == 405:
        headers["Allow"] = ", ".join(allowed_methods(request)) or headers.get("Allow", "")
    return error_response(exc.status_code, error_type, message, headers or None)


# Validation errors with a domain name of their own (raised as PydanticCustomError in the contract).
DOMAIN_VALIDATION_TYPES = ("invalid_region",)


def validation_error_type(errors: list[dict[str, Any]]) -> str:
    """``invalid_region`` when the region is what is wrong, else ``validation_error``."""
    kinds = {e.get("type") for e in errors}
    return next((t for t in DOMAIN_VALIDATION_TYPES if t in kinds), "validation_error")


async def _validation_error(_: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = list(exc.errors())
    return error_response(422, validation_error_type(errors), validation_message(errors))


async def _redis_error(request: Request, exc: Exception) -> JSONResponse:
    """503. Where Redis refuses the API for good (credentials, TLS trust) the message says so, since a retry
    cannot help: what ``/readyz`` shows while a deployment's Redis settings are wrong."""
    settings = getattr(request.app.state, "settings", None)
    url = settings.redis_url if settings is not None else ""
    problem = redis_setup_problem(exc, url, show_url=False)
    log.warning("redis unavailable: %s", redis_setup_problem(exc, url) or f"{type(exc).__name__}: {exc}")
    message = f"the job store refuses the API (its operator must fix this): {problem}" if problem \
        else "the job store (Redis) is unavailable; retry shortly"
    return error_response(503, "redis_unavailable", message, {"Retry-After": "2"})


async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error", exc_info=exc)
    return error_response(500, "internal_error", "internal error; it is in the server's log")


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(WavediffAPIError, _api_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(redis.RedisError, _redis_error)
    app.add_exception_handler(Exception, _unexpected)
