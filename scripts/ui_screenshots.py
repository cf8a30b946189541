"""Screenshots of the browser UI for the docs, against a running server with a bundled model:

    .venv/bin/wavediff serve --port 8000 &            # the bundled chair and table
    .venv/bin/python scripts/ui_screenshots.py http://127.0.0.1:8000 docs/

Drives the page as a user would (headless Debian Chromium, WebGL through SwiftShader): a generated chair,
then part replacement of its legs with the box drawn over it.
"""

from __future__ import annotations

import sys
from pathlib import Path

from playwright.sync_api import sync_playwright

ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
TIMEOUT_MS = 300_000


def _run(page, form: str) -> None:  # type: ignore[no-untyped-def]
    before = page.inner_text("#job-id")
    page.click(f"{form} button[type=submit]")
    page.wait_for_function("(id) => document.querySelector('#job-id').textContent !== id", arg=before)
    page.wait_for_selector("#job-status[data-status=succeeded]", timeout=TIMEOUT_MS)
    page.wait_for_selector("#viewer[data-state=loaded]")
    page.wait_for_timeout(800)


def main(base: str, out: Path) -> None:
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 820})
        page.goto(base)
        page.wait_for_function("() => document.querySelector('#model').options.length > 0")
        page.select_option("#model", "chair")
        page.fill("#form-generate input[name=n]", "2")
        page.fill("#form-generate input[name=seed]", "5")
        _run(page, "#form-generate")
        page.screenshot(path=str(out / "ui_generate.png"))
        page.click("#tabs button[data-tab=part-replace]")
        page.select_option("#form-part-replace fieldset[data-name=b] select", "seed")
        page.fill("#form-part-replace fieldset[data-name=b] input", "9")
        page.fill("#region-max-y", "-0.35")
        _run(page, "#form-part-replace")
        page.screenshot(path=str(out / "ui_part_replace.png"))
        browser.close()


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2]))
