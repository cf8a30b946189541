"""The browser UI at ``/`` and the API docs at ``/docs``, both served from this process and working offline.

The UI (``static/app/``) is plain ES modules that call only the public ``/v1`` API, as users' code does;
its third-party files (three.js, Swagger UI) come from the npm registry at set-up time
(``scripts/build_ui.sh`` → ``static/vendor/``, gitignored), never from a CDN at run time. Without that
bundle, ``/`` and ``/docs`` answer 503 with the command that installs it; the API itself is unaffected.
"""

from __future__ import annotations

import base64
import hashlib
import html
import re
from functools import cache
from pathlib import Path

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, Response
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

STATIC = Path(__file__).with_name("static")
APP_DIR = STATIC / "app"
VENDOR_DIR = STATIC / "vendor"
# What the pages load from the bundle (tests/test_ui_static.py follows their imports); any one missing means
# the bundle is not (fully) installed. The exporters make the UI's OBJ, PLY and STL downloads from the GLB.
VENDOR_FILES = ("three/three.module.js", "three/three.core.js", "three/addons/loaders/GLTFLoader.js",
                "three/addons/utils/BufferGeometryUtils.js", "three/addons/utils/SkeletonUtils.js",
                "three/addons/controls/OrbitControls.js", "three/addons/exporters/OBJExporter.js",
                "three/addons/exporters/PLYExporter.js", "three/addons/exporters/STLExporter.js",
                "swagger-ui/swagger-ui-bundle.js", "swagger-ui/swagger-ui.css")
INSTALL_HINT = "make ui   # or: scripts/build_ui.sh (needs npm; installs three.js and Swagger UI from npm)"
_IMPORTMAP = re.compile(r'<script type="importmap">(.*?)</script>', re.S)

# Headers of every UI, docs and static response: no sniffing, no framing, no referrer leaks.
SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Opener-Policy": "same-origin",
}


def bundle_missing() -> list[str]:
    """Vendor files the pages need that are not installed."""
    return [name for name in VENDOR_FILES if not (VENDOR_DIR / name).is_file()]


@cache
def _index() -> tuple[str, str]:
    """The page and its Content-Security-Policy. The import map is the page's only inline script (browsers
    do not load import maps from files), so the policy allows exactly it, by hash."""
    page = (APP_DIR / "index.html").read_text(encoding="utf-8")
    found = _IMPORTMAP.search(page)
    scripts = "'self'"
    if found:
        digest = base64.b64encode(hashlib.sha256(found.group(1).encode()).digest()).decode()
        scripts += f" 'sha256-{digest}'"
    policy = (f"default-src 'self'; script-src {scripts}; style-src 'self'; img-src 'self' data: blob:; "
              "connect-src 'self'; worker-src 'self' blob:; object-src 'none'; base-uri 'none'; "
              "form-action 'none'; frame-ancestors 'none'")
    return page, policy


def _not_installed(what: str) -> HTMLResponse:
    missing = ", ".join(bundle_missing())
    body = (f"<!doctype html><title>wavediff: {what} not installed</title><h1>The {what} is not installed</h1>"
            f"<p>Its browser files are missing ({html.escape(missing)}). Install them on the server with</p>"
            f"<pre>{html.escape(INSTALL_HINT)}</pre><p>and reload. The API works without them: "
            "<code>/v1/models</code>, <code>/openapi.json</code>.</p>")
    return HTMLResponse(body, status_code=503)


class SecurityHeaders:
    """Pure ASGI middleware adding :data:`SECURITY_HEADERS` to responses under ``prefixes`` (and ``/``)."""

    def __init__(self, app: ASGIApp, prefixes: tuple[str, ...]) -> None:
        self.app = app
        self.prefixes = prefixes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = scope.get("path", "")
        if scope["type"] != "http" or not (path == "/" or path.startswith(self.prefixes)):
            await self.app(scope, receive, send)
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", [])}
                extra = [(k.lower().encode(), v.encode()) for k, v in SECURITY_HEADERS.items()
                         if k.lower().encode() not in present]
                message["headers"] = [*message.get("headers", []), *extra]
            await send(message)

        await self.app(scope, receive, with_headers)


def install_ui(app: FastAPI) -> None:
    """Mount the UI at ``/`` (+ ``/ui/app``, ``/ui/vendor``) and offline Swagger UI at ``/docs``.
    Create the app with ``docs_url=None`` so that FastAPI's CDN-backed page is not mounted."""
    app.mount("/ui/app", StaticFiles(directory=APP_DIR), name="ui-app")
    app.mount("/ui/vendor", StaticFiles(directory=VENDOR_DIR, check_dir=False), name="ui-vendor")
    app.add_middleware(SecurityHeaders, prefixes=("/ui/", "/docs"))

    @app.get("/", include_in_schema=False, response_class=HTMLResponse)
    async def index() -> Response:
        if bundle_missing():
            return _not_installed("wavediff UI")
        page, policy = _index()
        return HTMLResponse(page, headers={"Content-Security-Policy": policy, "Cache-Control": "no-cache"})

    @app.get("/docs", include_in_schema=False, response_class=HTMLResponse)
    async def docs() -> Response:
        if bundle_missing():
            return _not_installed("API documentation (Swagger UI)")
        # validatorUrl None: Swagger UI would otherwise send the schema to validator.swagger.io.
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json", title="wavediff API",
                                   swagger_js_url="/ui/vendor/swagger-ui/swagger-ui-bundle.js",
                                   swagger_css_url="/ui/vendor/swagger-ui/swagger-ui.css",
                                   swagger_favicon_url="/ui/app/favicon.svg",
                                   swagger_ui_parameters={"validatorUrl": None})
