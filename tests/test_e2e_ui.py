"""The browser UI in a real browser: headless Debian Chromium (WebGL through SwiftShader) driven by Playwright,
against a real ``wavediff serve`` (its redis-server and a worker of the tiny model) that requires an API key.

Every request the page makes is checked to stay on this machine. Skipped where Chromium or the UI bundle
is missing, unless ``WAVEDIFF_REQUIRE_BROWSER=1`` (``make test`` sets it), which turns the skip into a failure.
"""

from __future__ import annotations

import base64
import io
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import pytest
from service_fixtures import EmbeddedServe, setup_missing

from wavediff.client.formats import sniff_format
from wavediff.server.ui import bundle_missing

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow

API_KEY = "ui-test-key"
BACKGROUND = np.array([0xE9, 0xE6, 0xDF])  # the view's clear colour (viewer.js)
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic"]
JOB_TIMEOUT_MS = 120_000


@pytest.fixture(scope="module")
def chromium() -> str:
    path = os.environ.get("WAVEDIFF_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        setup_missing("no Chromium (apt-get install chromium)")
    if bundle_missing():
        setup_missing(f"UI bundle not installed ({', '.join(bundle_missing())}): run scripts/build_ui.sh")
    sync_api = pytest.importorskip("playwright.sync_api")
    assert sync_api is not None
    return str(path)


@pytest.fixture(scope="module")
def serve(redis_binary: str, tiny_model: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[EmbeddedServe]:
    server = EmbeddedServe(tmp_path_factory.mktemp("ui_serve"), "--model", str(tiny_model),
                           env={"WAVEDIFF_API_KEY": API_KEY})
    try:
        server.wait_ready(workers=1)
        yield server
    finally:
        server.stop()
        server.kill()


class Browser:
    """One browser context (so the gallery in localStorage carries from test to test) and what it saw."""

    def __init__(self, playwright: Any, executable: str, base: str) -> None:
        self.browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
        self.context = self.browser.new_context(viewport={"width": 1280, "height": 860})
        self.base = base
        self.offsite: list[str] = []
        self.context.route("**/*", self._route)

    def _route(self, route: Any) -> None:
        host = urlsplit(route.request.url).hostname
        if host in ("127.0.0.1", "localhost"):
            route.continue_()
        else:  # never reached on a machine without internet; recorded so a test fails on it
            self.offsite.append(route.request.url)
            route.abort()

    def page(self, path: str = "/", key: bool = True) -> tuple[Any, list[str]]:
        """A new page at ``path`` and the console errors and page errors it raises."""
        page = self.context.new_page()
        problems: list[str] = []
        page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        if key:
            page.add_init_script(f"localStorage.setItem('wavediff.apiKey', {API_KEY!r})")
        page.goto(self.base + path)
        return page, problems


@pytest.fixture(scope="module")
def browser(chromium: str, serve: EmbeddedServe) -> Iterator[Browser]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = Browser(p, chromium, serve.url)
        yield b
        assert not b.offsite, f"the page reached off this machine: {b.offsite}"
        b.browser.close()


def _wait_job(page: Any, status: str = "succeeded") -> None:
    page.wait_for_selector(f"#job-status[data-status={status}]", timeout=JOB_TIMEOUT_MS)


def _shape_pixels(page: Any) -> float:
    """Share of the view's central area that is not background: the shape was drawn."""
    from PIL import Image

    shot = np.asarray(Image.open(io.BytesIO(page.locator("#viewer canvas").screenshot())).convert("RGB"), dtype=int)
    h, w, _ = shot.shape
    centre = shot[h // 4: 3 * h // 4, w // 4: 3 * w // 4]
    return float((np.abs(centre - BACKGROUND).sum(-1) > 30).mean())


def _submit_and_render(page: Any, form: str) -> None:
    """Submit ``form``, wait for its job to succeed and for the view to draw its first shape."""
    page.evaluate("""() => { window.__loads = [];
        document.querySelector('#viewer').addEventListener('shape-load', e => window.__loads.push(e.detail)); }""")
    before = page.inner_text("#job-id")
    page.click(f"{form} button[type=submit]")
    page.wait_for_function("(id) => document.querySelector('#job-id').textContent !== id", arg=before)
    _wait_job(page)
    page.wait_for_function("() => window.__loads.length > 0", timeout=JOB_TIMEOUT_MS)


def _download(page: Any, card: Any, fmt: str) -> tuple[str, bytes]:
    """Click a result's download button and wait for the file the page hands the browser."""
    with page.expect_download(timeout=JOB_TIMEOUT_MS) as caught:
        card.get_by_role("button", name=fmt.upper(), exact=True).click()
    download = caught.value
    data = Path(download.path()).read_bytes()  # path() waits for the download to finish
    assert download.failure() is None
    return download.suggested_filename, data


def _check_downloads(page: Any, card: Any, job_id: str) -> None:
    """The card's GLB (the stored file) and its OBJ, PLY and STL (converted in the browser from that GLB): each
    named ``<job>_0.<fmt>``, of its own format, and the same mesh: its triangles, its distinct vertices and its
    bounds. OBJ and PLY keep the GLB's indexed vertices as they are; STL, a triangle soup, has them merged."""
    import trimesh

    meshes = {}
    for fmt in ("glb", "obj", "ply", "stl"):
        name, data = _download(page, card, fmt)
        assert name == f"{job_id}_0.{fmt}"
        assert sniff_format(data) == fmt, (fmt, data[:64])
        if fmt == "ply":
            assert data.startswith(b"ply\nformat binary_little_endian 1.0\n")
        if fmt == "stl":
            assert len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")  # binary
        meshes[fmt] = (trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh", process=False),
                       trimesh.load(io.BytesIO(data), file_type=fmt, force="mesh"))
    raw, glb = meshes["glb"]
    assert len(glb.faces) > 100 and len(glb.vertices) > 50
    for fmt, (as_stored, merged) in meshes.items():
        assert len(merged.faces) == len(glb.faces), fmt
        assert len(np.unique(merged.vertices, axis=0)) == len(np.unique(glb.vertices, axis=0)), fmt
        assert np.allclose(merged.bounds, glb.bounds, atol=1e-5), (fmt, merged.bounds, glb.bounds)
        if fmt != "stl":
            assert len(as_stored.vertices) == len(raw.vertices) and len(as_stored.faces) == len(raw.faces), fmt


def test_page_asks_for_the_key_then_loads_models_without_errors(browser: Browser) -> None:
    page, problems = browser.page(key=False)
    page.wait_for_selector("#error:not([hidden])")
    assert "401" in page.inner_text("#error") and "API key" in page.inner_text("#error")
    problems.clear()  # the 401 itself is logged by the browser as a failed resource
    page.fill("#api-key", API_KEY)
    page.press("#api-key", "Enter")
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    assert page.input_value("#model") == "tiny"
    assert page.is_hidden("#error")
    page.close()
    page, problems = browser.page()
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    page.wait_for_load_state("networkidle")  # every request of the start-up answered: any error is logged
    assert problems == []
    page.close()


def _watch_progress(page: Any) -> None:
    """Collect every value the progress bar shows (window.__steps)."""
    page.evaluate("""() => { window.__steps = new Set();
        new MutationObserver(() => window.__steps.add(document.querySelector('#job-progress').value))
            .observe(document.querySelector('#job-stage'), {childList: true, characterData: true, subtree: true}); }""")


def test_generate_draws_the_shapes_and_downloads_every_format(browser: Browser) -> None:
    page, problems = browser.page()
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    page.fill("#form-generate input[name=n]", "2")
    page.fill("#form-generate input[name=seed]", "11")
    page.select_option("#form-generate select[name=sampler]", "ddim")
    page.fill("#form-generate input[name=steps]", "60")
    _submit_and_render(page, "#form-generate")
    assert page.locator(".result").count() == 2
    assert page.get_attribute("#viewer", "data-state") == "loaded"
    assert _shape_pixels(page) > 0.02
    assert page.locator(".result").first.locator("button", has_text="GLB").count() == 1
    _check_downloads(page, page.locator(".result").first, page.inner_text("#job-id").strip())
    assert page.locator("#gallery li").first.inner_text().endswith("succeeded, 2 shapes")
    assert problems == []
    page.close()


def test_an_uploaded_mesh_is_inverted_and_drawn(browser: Browser, furniture_dir: Path) -> None:
    """A z-up copy of a chair (as CAD tools write it), dropped with the up selector at +z: the form sends
    up, and frame=model, the frame the view draws in."""
    import trimesh

    from wavediff.models.representation.frame import UP_ROTATIONS

    page, problems = browser.page()
    page.click("#tabs button[data-tab=invert]")
    chair = trimesh.load(furniture_dir / "kenney_chair.glb", force="mesh")
    z_up = np.eye(4)
    z_up[:3, :3] = UP_ROTATIONS["+z"].T  # the model's y becomes the file's z
    data = chair.apply_transform(z_up).export(file_type="glb")
    dropped = page.evaluate_handle("""([b64, name]) => {
        const transfer = new DataTransfer();
        transfer.items.add(new File([Uint8Array.from(atob(b64), c => c.charCodeAt(0))], name));
        return transfer; }""", [base64.b64encode(data).decode(), "chair_z_up.glb"])
    page.dispatch_event("#dropzone", "drop", {"dataTransfer": dropped})  # dragged in, as a user would
    assert "chair_z_up.glb" in page.inner_text("#drop-label")
    page.fill("#form-invert input[name=refine_steps]", "0")
    page.select_option("#form-invert select[name=mesh_upsample]", "3")  # the smoothed surface
    page.select_option("#form-invert select[name=up]", "+z")
    sent: list[bytes] = []
    page.on("request", lambda r: sent.append(r.post_data_buffer or b"") if r.url.endswith("/v1/invert") else None)
    _submit_and_render(page, "#form-invert")
    assert page.inner_text("#job-status").startswith("invert on tiny: succeeded")
    assert len(sent) == 1 and b'name="mesh_upsample"\r\n\r\n3\r\n' in sent[0]
    assert b'name="up"\r\n\r\n+z\r\n' in sent[0] and b'name="frame"\r\n\r\nmodel\r\n' in sent[0]
    assert _shape_pixels(page) > 0.02
    assert problems == []
    page.close()


def test_a_non_mesh_upload_shows_the_415_message(browser: Browser, tmp_path: Path) -> None:
    page, _ = browser.page()
    bogus = tmp_path / "notes.glb"
    bogus.write_text("these are not the vertices you are looking for\n")
    page.click("#tabs button[data-tab=invert]")
    page.set_input_files("#file", str(bogus))
    page.click("#form-invert button[type=submit]")
    page.wait_for_selector("#error:not([hidden])")
    text = page.inner_text("#error")
    assert text.startswith("415 unsupported_media_type") and "not a mesh" in text, text
    page.close()


def test_manipulation_jobs_run_from_the_gallery_shapes(browser: Browser) -> None:
    """Interpolate, part replace and part regenerate, each on shapes the earlier tests made."""
    page, problems = browser.page()
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    page.click("#tabs button[data-tab=interpolate]")
    a = page.input_value("#form-interpolate fieldset[data-name=a] select")
    b = page.input_value("#form-interpolate fieldset[data-name=b] select")
    assert a != b and "seed" not in (a, b)  # the two newest shapes of this browser
    page.fill("#form-interpolate input[name=alphas]", "0, 1")
    _submit_and_render(page, "#form-interpolate")
    assert page.locator(".result").count() == 2

    page.click("#tabs button[data-tab=part-replace]")
    page.wait_for_function("() => window.__loads.length > 1")  # source A drawn under the region box
    page.fill("#region-max-y", "0")  # a range input: fill sets its value and fires input
    assert page.inner_text("#region-max-y + output") == "0.00"
    _submit_and_render(page, "#form-part-replace")
    assert page.inner_text("#job-status").startswith("part-replace on tiny: succeeded")

    page.click("#tabs button[data-tab=part-regenerate]")
    page.fill("#form-part-regenerate input[name=n]", "2")
    _submit_and_render(page, "#form-part-regenerate")
    assert page.locator(".result").count() == 2
    assert problems == []
    page.close()


def test_the_progress_bar_moves_and_cancel_stops_the_job(browser: Browser) -> None:
    page, _ = browser.page()
    page.wait_for_function("() => document.querySelector('#model').options.length > 0")
    _watch_progress(page)
    page.fill("#form-generate input[name=n]", "16")
    page.select_option("#form-generate select[name=sampler]", "ddpm")
    page.fill("#form-generate input[name=steps]", "1000")  # minutes of sampling: canceled long before the end
    page.click("#form-generate button[type=submit]")
    page.wait_for_selector("#cancel:not([disabled])")
    # several progress events while it samples (a condition, not a count within a time)
    page.wait_for_function("() => window.__steps.size >= 3", timeout=JOB_TIMEOUT_MS)
    page.click("#cancel")
    _wait_job(page, "canceled")
    assert page.inner_text("#job-status").startswith("generate on tiny: canceled")
    page.close()


def test_api_docs_render_from_local_files(browser: Browser) -> None:
    page, problems = browser.page("/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
    assert "wavediff" in page.inner_text(".swagger-ui .info .title")
    page.wait_for_selector(".opblock-summary-path[data-path='/v1/generate']")
    assert problems == []
    page.close()
