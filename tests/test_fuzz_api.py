"""Property-based fuzzing of the whole API from its OpenAPI schema (schemathesis), against a real
``wavediff serve`` (its redis-server and a worker of the tiny model): every operation, multipart upload and
the job-id paths included, with stateful links (job ids from Location headers get polled, streamed,
cancelled and downloaded). ``--checks all`` must pass: no 5xx, no undocumented status code or header, no
schema-valid request rejected, no schema-violating request accepted.

Settings and the two documented exceptions are in tests/schemathesis/; runs are in docs/reliability.md. The
suite's bounded run draws 5 examples per operation and phase (``WAVEDIFF_FUZZ_EXAMPLES`` raises it; 12 took
about 6 minutes on 2 cores).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from service_fixtures import REPO, EmbeddedServe

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow

SEED = "20261215"
EXAMPLES = os.environ.get("WAVEDIFF_FUZZ_EXAMPLES", "5")


def test_schemathesis_finds_nothing(redis_binary: str, tiny_model: Path, tmp_path: Path) -> None:
    binary = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    if binary is None:
        pytest.skip("schemathesis is not installed (pip install -e '.[dev]')")
    serve = EmbeddedServe(tmp_path, "--model", str(tiny_model), "--log-level", "warning")
    try:
        serve.wait_ready(workers=1)
        folder = REPO / "tests" / "schemathesis"
        run = subprocess.run(
            [binary, "--config-file", str(folder / "schemathesis.toml"), "run", f"{serve.url}/openapi.json",
             "--checks", "all", "--exclude-checks", "use_after_free", "--seed", SEED, "--max-examples", EXAMPLES,
             "--workers", "2", "--request-timeout", "30", "--no-color"],
            env={**os.environ, "SCHEMATHESIS_HOOKS": str(folder / "hooks.py")}, capture_output=True, text=True,
            timeout=900)
        assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
        log = serve.log_text()
        assert "Traceback" not in log and "Exception" not in log, log[-4000:]  # no unhandled exception
    finally:
        serve.stop()
        serve.kill()
