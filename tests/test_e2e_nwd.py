"""An imported NWD model served end to end: ``import-nwd`` on checkpoint files saved as the authors' trainer
saves them, then a real redis-server, the API and a worker process serving the folder, through the SDK,
for all six job types.

The files hold a random-init model in the authors' architectures at a test size (``nwd-tiny``; the paper
size is checked by name and shape in test_nwd_import.py and numerically by benchmarks/parity_nwd.py),
written by nwd_files.py.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from wavediff.client import Client, JobStatus

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow
torch = pytest.importorskip("torch")
trimesh = pytest.importorskip("trimesh")

REGION = [{"min": [-1, -1, -1], "max": [1, 0, 1]}]
FAST = {"steps": 2, "delta_t": 1, "harmonize": 1}
WAIT = {"timeout": 300, "progress": False}


@pytest.fixture(scope="module")
def nwd_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from nwd_files import write_authors_files
    from typer.testing import CliRunner

    from wavediff.cli import app

    folder = tmp_path_factory.mktemp("nwd")
    files = write_authors_files(folder, "nwd-tiny", conditional=True)
    out = folder / "imported"
    result = CliRunner().invoke(app, ["import-nwd", "--generator", str(files["generator"]),
                                      "--detail", str(files["detail"]), "--encoder", str(files["encoder"]),
                                      "--unconditional", str(files["unconditional"]), "--out", str(out),
                                      "--preset", "nwd-tiny", "--category", "chair"])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def client(redis_server: Any, nwd_model: Path, log_dir: Path) -> Iterator[Client]:
    from service_fixtures import FAST_WORKER_ARGS, Stack

    stack = Stack(redis_server, nwd_model, log_dir)
    try:
        stack.add_worker(args=[*FAST_WORKER_ARGS, "--formats", "glb"])
        with Client(stack.url, timeout=60) as c:
            yield c
    finally:
        stack.stop()


def _mesh(data: bytes) -> Any:
    mesh = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh")
    assert len(mesh.faces) > 0 and (abs(mesh.vertices) <= 1.0 + 1e-4).all()  # the [-1, 1] frame
    return mesh


def test_the_imported_model_serves_all_six_job_types(client: Client) -> None:
    (card,) = client.models()
    assert (card.preset, card.resolution, card.coarse_size, card.detail_size) == ("nwd-tiny", 256, 46, 76)
    assert card.has_encoder and card.workers == 1

    gen = client.generate(n=2, seed=5, sampler="ddim", steps=2)
    info = gen.wait(**WAIT)
    assert info.status is JobStatus.succeeded and len(info.results) == 2
    blob = _mesh(gen.result(0))
    handles = [r.handle for r in info.results]
    assert all(handles)

    inv = client.invert(gen.result(1), refine_steps=0, steps=2, filename="s.glb", frame="model")  # [-1, 1]
    inv_info = inv.wait(**WAIT)
    assert inv_info.status is JobStatus.succeeded and inv_info.results[0].chamfer is not None
    _mesh(inv.result(0))

    jobs = {
        "interpolate": client.interpolate(handles[0], handles[1], [0.5], steps=2),
        "part-replace": client.part_replace(handles[0], handles[1], REGION, **FAST),
        "part-interpolate": client.part_interpolate(handles[0], inv_info.results[0].handle, REGION, [0.5], **FAST),
        "part-regenerate": client.part_regenerate(handles[0], REGION, n=1, **FAST),
    }
    for name, job in jobs.items():
        done = job.wait(**WAIT)
        assert done.status is JobStatus.succeeded, (name, done.error)
        _mesh(job.result(0))
    assert len(blob.faces) < 500_000  # the bias makes sparse blobs, not a random field's surface
