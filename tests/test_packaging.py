"""The wheel users install: one ``wavediff`` namespace, the bundled model inside, a light base install."""

from __future__ import annotations

import email
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("setuptools")
    src = tmp_path_factory.mktemp("src")
    # a copy of the tracked tree, so the build leaves nothing (build/, *.egg-info) in the checkout
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, text=True, check=True).stdout
    for name in files.splitlines():
        if (REPO / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, src / name)
    out = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(out),
                    str(src)], check=True, capture_output=True)
    (built,) = out.glob("wavediff-*.whl")
    return built


def test_the_wheel_holds_only_the_wavediff_namespace(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert all(t == "wavediff" or t.startswith("wavediff-") for t in tops), sorted(tops)
    for module in ("wavediff/models/inference/pipeline.py", "wavediff/client/sdk.py", "wavediff/server/app.py",
                   "wavediff/worker/protocol.py", "wavediff/cli/__init__.py"):
        assert module in names
    assert "wavediff/models/weights/chair/generator.safetensors" in names  # the bundled model ships
    assert "wavediff/server/static/app/index.html" in names  # the UI ships; npm's working files do not
    assert not any("node_modules" in n or n.endswith("package-lock.json") for n in names)


def test_the_base_install_is_the_light_sdk(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        meta_name = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        meta = email.message_from_bytes(z.read(meta_name))
    base = [r for r in meta.get_all("Requires-Dist") or [] if "extra ==" not in r]
    heavy = [r for r in base if r.split(">")[0].split("=")[0].strip().lower() in {"torch", "fastapi", "redis"}]
    assert base and not heavy, base
