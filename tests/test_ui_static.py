"""The UI's static routes without a browser: headers, the offline docs page, the missing-bundle page, and
that every module the pages import is served from this machine."""

from __future__ import annotations

import base64
import hashlib
import json
import posixpath
import re
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from service_fixtures import setup_missing

from wavediff.server import ui
from wavediff.server.app import create_app
from wavediff.server.settings import ServerSettings

with warnings.catch_warnings():  # starlette's note about httpx versions is not ours to fix
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient


@pytest.fixture
def client() -> Iterator[Any]:
    # Redis is never reached: the UI routes do not touch it, and connections open lazily.
    with TestClient(create_app(ServerSettings(redis_url="redis://127.0.0.1:1/0")),
                    raise_server_exceptions=False) as c:
        yield c


@pytest.fixture
def bundle() -> None:
    if ui.bundle_missing():
        setup_missing(f"UI bundle not installed ({', '.join(ui.bundle_missing())}): run scripts/build_ui.sh")


def test_the_page_allows_only_its_own_import_map_as_inline_script(client: Any, bundle: None) -> None:
    resp = client.get("/")
    assert resp.status_code == 200 and resp.headers["content-type"].startswith("text/html")
    importmap = re.search(r'<script type="importmap">(.*?)</script>', resp.text, re.S)
    assert importmap
    digest = base64.b64encode(hashlib.sha256(importmap.group(1).encode()).digest()).decode()
    policy = resp.headers["content-security-policy"]
    assert f"script-src 'self' 'sha256-{digest}';" in policy and "connect-src 'self'" in policy
    assert "frame-ancestors 'none'" in policy


@pytest.mark.parametrize("path", ["/", "/ui/app/app.js", "/ui/vendor/three/three.module.js", "/docs"])
def test_ui_and_docs_responses_carry_the_security_headers(client: Any, bundle: None, path: str) -> None:
    resp = client.get(path)
    assert resp.status_code == 200, resp.text
    for name, value in ui.SECURITY_HEADERS.items():
        assert resp.headers[name] == value, name


def test_api_routes_are_left_alone(client: Any) -> None:
    assert "x-frame-options" not in client.get("/healthz").headers


def test_the_docs_page_loads_nothing_from_elsewhere(client: Any, bundle: None) -> None:
    page = client.get("/docs").text
    urls = re.findall(r"""(?:src|href|url)\s*[=:]\s*['"]([^'"]+)['"]""", page)
    assert urls and all(u.startswith("/") for u in urls), urls
    assert "validatorUrl" in page and '"validatorUrl": null' in page
    for url in urls:
        assert client.get(url).status_code == 200, url


def test_the_ui_is_not_in_the_api_schema_and_redoc_is_gone(client: Any) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    assert "/" not in paths and "/docs" not in paths
    resp = client.get("/redoc")  # it would load its script and fonts from CDNs
    assert resp.status_code == 404 and resp.json()["error_type"] == "not_found"


def test_static_routes_serve_only_their_folders(client: Any) -> None:
    for path in ["/ui/app/../ui.py", "/ui/vendor/%2e%2e/package.json", "/ui/app/%2e%2e/%2e%2e/app.py",
                 "/ui/node_modules/three/package.json"]:
        assert client.get(path).status_code == 404, path


def test_without_the_bundle_the_pages_say_how_to_install_it(client: Any, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ui, "VENDOR_DIR", tmp_path)
    for path in ["/", "/docs"]:
        resp = client.get(path)
        assert resp.status_code == 503 and "make ui" in resp.text and "three/three.module.js" in resp.text
    assert client.get("/healthz").status_code == 200  # the API itself is unaffected


def test_every_module_the_ui_imports_is_served(client: Any, bundle: None) -> None:
    """Follow the import graph from app.js through the import map: each module answers 200 as JavaScript."""
    page = client.get("/").text
    imports = json.loads(re.search(r'<script type="importmap">(.*?)</script>', page, re.S).group(1))["imports"]

    def resolve(spec: str, base: str) -> str:
        if spec.startswith(("./", "../")):
            return posixpath.normpath(posixpath.join(posixpath.dirname(base), spec))
        prefix = max((k for k in imports if spec == k or (k.endswith("/") and spec.startswith(k))), key=len)
        return imports[prefix] + spec[len(prefix):]

    seen, todo = set(), ["/ui/app/app.js"]
    while todo:
        url = todo.pop()
        if url in seen:
            continue
        seen.add(url)
        resp = client.get(url)
        assert resp.status_code == 200 and "javascript" in resp.headers["content-type"], url
        for spec in re.findall(r"""^\s*(?:import|export)\s[^'"]*?from\s*['"]([^'"]+)['"]""", resp.text, re.M):
            todo.append(resolve(spec, url))
    assert {"/ui/app/viewer.js", "/ui/app/convert.js", "/ui/vendor/three/three.core.js",
            "/ui/vendor/three/addons/loaders/GLTFLoader.js"} <= seen
    # the OBJ, PLY and STL downloads are converted in the browser with three.js's exporters
    assert {f"/ui/vendor/three/addons/exporters/{name}Exporter.js" for name in ("OBJ", "PLY", "STL")} <= seen
    # and every module the page imports from the bundle is one the bundle check requires
    assert {url.removeprefix("/ui/vendor/") for url in seen if url.startswith("/ui/vendor/")} <= set(ui.VENDOR_FILES)


@pytest.mark.parametrize("name", ui.VENDOR_FILES)
def test_every_vendor_file_the_pages_need_is_served(client: Any, bundle: None, name: str) -> None:
    resp = client.get(f"/ui/vendor/{name}")
    assert resp.status_code == 200 and resp.content, name
    for header, value in ui.SECURITY_HEADERS.items():
        assert resp.headers[header] == value, header
