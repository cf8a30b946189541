"""Request body limits enforced while the body streams in, before any parser buffers it: a size per path
(the largest body a route can use) and an idle timeout per read (a client that stops sending mid-body)."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from wavediff.server.errors import error_response

SMALL_BODY_BYTES = 1 * 2**20  # every route without an upload: a generate body is a few hundred bytes
BODY_IDLE_TIMEOUT_S = 30.0


class BodyTooLarge(HTTPException):
    """An HTTPException so that FastAPI's body parsing re-raises it to the 413 handler unchanged."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"request body is over the limit of {limit / 2**20:g} MB for this route")


class BodyStalled(HTTPException):
    def __init__(self, seconds: float) -> None:
        super().__init__(408, f"the request body stopped arriving for {seconds:g} s")


class BodySizeLimit:
    """Pure ASGI middleware: 413 at once when Content-Length is over the path's limit, else count the
    streamed bytes (chunked uploads too) and stop reading past it; 408 when a body read idles past
    ``idle_timeout``. ``limits`` maps path prefixes to bytes; other paths get ``default_bytes``."""

    def __init__(self, app: ASGIApp, limits: Sequence[tuple[tuple[str, ...], int]],
                 default_bytes: int = SMALL_BODY_BYTES, idle_timeout: float = BODY_IDLE_TIMEOUT_S) -> None:
        self.app = app
        self.limits = limits
        self.default = default_bytes
        self.idle_timeout = idle_timeout

    def limit_for(self, path: str) -> int:
        return next((n for prefixes, n in self.limits if path.startswith(prefixes)), self.default)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        max_bytes = self.limit_for(scope["path"])
        length = Headers(scope=scope).get("content-length")
        if length is not None and length.isdigit() and int(length) > max_bytes:
            exc = BodyTooLarge(max_bytes)
            await error_response(413, "payload_too_large", exc.detail)(scope, receive, send)
            return
        received, body_done = 0, False

        async def limited_receive() -> Message:
            nonlocal received, body_done
            if body_done:  # what follows the body is http.disconnect, which a stream may await for hours
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), self.idle_timeout)
            except TimeoutError:
                raise BodyStalled(self.idle_timeout) from None
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > max_bytes:
                    raise BodyTooLarge(max_bytes)
                body_done = not message.get("more_body", False)
            else:
                body_done = True
            return message

        await self.app(scope, limited_receive, send)
