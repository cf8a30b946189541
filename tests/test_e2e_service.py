"""End to end: a private redis-server, the API under uvicorn and one worker subprocess on the tiny random
model, driven through the SDK and plain HTTP. Steps are kept tiny (1-4) so the module runs in ~1-2 min."""

from __future__ import annotations

import asyncio
import io
import os
import signal
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from wavediff.client import AsyncClient, Client, JobStatus
from wavediff.client.errors import InvalidInput, InvalidMesh, JobCanceled, JobNotFound, ResultNotFound
from wavediff.client.formats import sniff_format

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow
trimesh = pytest.importorskip("trimesh")

# Job errors a bad upload may end in: all typed, none internal.
UPLOAD_ERRORS = {"invalid_mesh", "mesh_too_large", "empty_surface"}
# The cheap formats only (OBJ/OFF text export is ~10x slower); also exercises --formats.
STORED = ["--formats", "glb,ply,stl"]


@pytest.fixture(scope="module")
def stack(make_stack: Any) -> Any:
    s = make_stack()
    s.add_worker(args=[*s.fast_worker_args, *STORED])
    return s


@pytest.fixture
def client(stack: Any) -> Iterator[Client]:
    with Client(stack.url, timeout=30) as c:
        yield c


def _mesh(data: bytes) -> Any:
    return trimesh.load(io.BytesIO(data), file_type="glb", force="mesh")


def test_generate_poll_download(client: Client, stack: Any) -> None:
    assert client.ready()["status"] == "ready"
    assert [m.name for m in client.models()] == ["tiny"]
    job = client.generate(n=2, seed=11, steps=2)
    info = job.wait(timeout=120, progress=False)
    assert info.status is JobStatus.succeeded and info.attempts == 1 and info.batch_size == 2
    assert info.model == "tiny" and info.results[0].model == "tiny"  # the only model: every job's default
    assert [r.seed for r in info.results] == [11, 12]
    assert {"sampling", "meshing", "queue_wait", "total"} <= set(info.timings)
    for k in (0, 1):
        mesh = job.mesh(k)
        assert len(mesh.faces) > 0 and len(mesh.vertices) == info.results[k].vertices
    raw = httpx.get(f"{stack.url}{info.result_url}")
    assert raw.headers["content-type"] == "model/gltf-binary" and raw.content[:4] == b"glTF"
    assert sniff_format(job.result(0, "ply")) == "ply" and sniff_format(job.result(1, "stl")) == "stl"
    missing = httpx.get(f"{stack.url}{info.result_url}", params={"format": "obj"})  # not in this worker's --formats
    assert missing.status_code == 404 and "available: glb, ply, stl" in missing.json()["error"]
    assert '"format": "obj"' in missing.json()["error"]  # says how to get it
    assert sniff_format(job.result(0, "obj")) == "obj"  # the SDK converts it from the GLB
    with pytest.raises(ResultNotFound):
        job.result(2)
    obj_job = client.generate(seed=11, steps=2, format="obj", join_gaps=0.1)  # the job's own format is stored
    obj_info = obj_job.wait(timeout=120, progress=False)
    assert sniff_format(obj_job.result()) == "obj"
    assert obj_info.params["join_gaps"] == 0.1 and obj_info.results[0].iso_level is not None
    assert info.results[0].iso_level == 0.0  # the tiny model's default: the zero level set
    # generated shapes carry z = Enc(C) (the tiny model has an encoder): every result is a shape handle
    assert info.results[1].handle == f"{job.id}.1" and np.load(io.BytesIO(job.latent(1)))["z"].shape == (16,)
    metrics = httpx.get(f"{stack.url}/metrics").text
    assert 'wavediff_jobs_total{model="tiny",status="succeeded",type="generate"}' in metrics
    assert 'wavediff_workers{model="tiny",state="ready"} 1.0' in metrics and "wavediff_batch_size_bucket" in metrics


def test_invert_an_uploaded_chair(client: Client, furniture_dir: Path, tmp_path: Path) -> None:
    job = client.invert(furniture_dir / "kenney_chair.glb", seed=1, steps=2, refine_steps=2)
    info = job.wait(timeout=120, progress=False)
    assert info.params["file_type"] == "glb" and info.results[0].chamfer is not None
    assert len(job.mesh().faces) > 0
    code = np.load(io.BytesIO(job.latent(0)))  # refined by default: z and the projection offsets
    assert code["z"].shape == (16,) and code["offset"].ndim == 1 and np.isfinite(code["offset"]).all()
    saved = job.save(tmp_path / "chair.stl")
    assert sniff_format(saved.read_bytes()) == "stl"
    flat = client.invert(b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", steps=1, refine_steps=0)  # all vertices coincide
    with pytest.raises(InvalidMesh, match="zero extent"):
        flat.wait(timeout=60, progress=False)
    assert flat.status().error.error_type == "invalid_mesh"  # type: ignore[union-attr]


def test_reconstruct_from_points_and_an_image(client: Client, stack: Any) -> None:
    """A point cloud and a rendered view through the API to a worker: meshes and shape handles that the
    other jobs take; an image with no object fails with a reason."""
    from PIL import Image

    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.evaluation.render import render_mesh
    from wavediff.models.evaluation.sampling import sample_surface
    from wavediff.models.representation.meshing import volume_to_mesh

    chair = volume_to_mesh(make_shape("chair", 4).tsdf(32))
    cloud = io.BytesIO()
    np.save(cloud, sample_surface(chair, 2048, seed=0) + np.random.default_rng(0).normal(0, 0.01, (2048, 3)))
    points = client.reconstruct(cloud.getvalue(), seed=2, steps=2)
    view = io.BytesIO()
    Image.fromarray(render_mesh(chair, 128, yaw_deg=70.0)).save(view, "PNG")
    image = client.reconstruct(view.getvalue(), steps=2, format="ply")
    for job, kind in ((points, "points"), (image, "image")):
        info = job.wait(timeout=120, progress=False)
        assert info.params["input_kind"] == kind and info.results[0].handle == f"{job.id}.0"
        assert "encoding" in info.timings and np.load(io.BytesIO(job.latent(0)))["noise"].ndim == 4
    assert len(points.mesh().faces) > 0 and sniff_format(image.result()) == "ply"
    mix = client.interpolate(f"{points.id}.0", f"{image.id}.0", [0.0, 1.0], steps=2)
    assert len(mix.wait(timeout=120, progress=False).results) == 2
    blank = io.BytesIO()
    Image.new("RGB", (64, 64), "white").save(blank, "PNG")
    empty = client.reconstruct(blank.getvalue(), steps=1)
    with pytest.raises(InvalidInput, match="no object found"):
        empty.wait(timeout=60, progress=False)
    assert client.models()[0].reconstruct == ["image", "points"]


def test_sse_late_subscriber_gets_one_snapshot_with_the_history(client: Client) -> None:
    job = client.generate(seed=5, steps=4)
    final = job.wait(timeout=120, progress=False)
    events = list(job.events())  # subscribed after the end: the final state, once, then the stream ends
    assert [e.status for e in events] == [JobStatus.succeeded]
    stages = [s.stage for s in events[0].stages]
    assert stages[:1] == ["sampling"] and "meshing" in stages, stages
    sampling = events[0].stages[0]
    assert sampling.step == sampling.total == 4
    assert events[0].stages == final.stages  # polling and the stream tell the same history


def test_sse_streams_from_queued_to_done(client: Client, stack: Any) -> None:
    worker = stack.workers[0]
    os.kill(worker.pid, signal.SIGSTOP)  # a real gate: nothing can start while the only worker is stopped
    try:
        job = client.generate(seed=6, steps=4)
        events = job.events()
        first = next(events)
        assert first.status is JobStatus.queued and first.stages == [] and first.progress is None
    finally:
        os.kill(worker.pid, signal.SIGCONT)
    rest = list(events)
    order = [JobStatus.queued, JobStatus.running, JobStatus.succeeded]
    statuses = [first.status, *(e.status for e in rest)]
    assert statuses[-1] is JobStatus.succeeded and statuses == sorted(statuses, key=order.index), statuses
    assert [s.stage for s in rest[-1].stages][:1] == ["sampling"]
    # a reconnect with a Last-Event-ID still gets the final state, once
    with httpx.Client(base_url=stack.url) as http, \
            http.stream("GET", f"/v1/jobs/{job.id}/events", headers={"Last-Event-ID": "999999"}) as resp:
        body = resp.read().decode()
    assert body.count("event: done") == 1 and "event: progress" not in body


def test_cancel_queued_and_running(client: Client, stack: Any) -> None:
    running = client.generate(seed=1, steps=1000)
    stack.wait_until(lambda: (i := running.status()).status is JobStatus.running and i.progress, 60,
                     "the long job to run")
    queued = client.generate(seed=2, steps=2)  # the only worker is busy: this one waits
    assert queued.status().status is JobStatus.queued
    assert queued.cancel().status is JobStatus.canceled
    assert running.cancel().cancel_requested
    final = stack.wait_until(lambda: (i := running.status()).status.finished and i, 30, "cancel to land")
    assert final.status is JobStatus.canceled and final.error.error_type == "canceled"  # type: ignore[union-attr]
    assert final.progress is not None and final.progress.step < 1000
    # the canceled queued job is skipped by the worker, never started
    after = client.generate(seed=3, steps=1)
    after.wait(timeout=60, progress=False)
    q = queued.status()
    assert q.status is JobStatus.canceled and q.started_at is None and q.attempts == 0
    with pytest.raises(JobCanceled):
        queued.wait(timeout=5, progress=False)


def test_twenty_concurrent_jobs_are_batched_and_exact(stack: Any) -> None:
    worker = stack.workers[0]

    async def run() -> list[tuple[Any, bytes]]:
        async with AsyncClient(stack.url) as c:
            os.kill(worker.pid, signal.SIGSTOP)  # a real gate: all 20 are queued before the worker reads one
            try:
                jobs = await asyncio.gather(*(c.generate(seed=100 + i % 4, steps=2) for i in range(20)))
            finally:
                os.kill(worker.pid, signal.SIGCONT)
            infos = await asyncio.gather(*(j.wait(timeout=240, poll_interval=0.3) for j in jobs))
            glbs = await asyncio.gather(*(j.result() for j in jobs))
            return list(zip(infos, glbs, strict=True))

    done = asyncio.run(run())
    assert all(info.status is JobStatus.succeeded for info, _ in done)
    assert max(info.batch_size or 0 for info, _ in done) > 1, "jobs should have shared batches"
    by_seed: dict[int, list[tuple[Any, bytes]]] = {}
    for info, glb in done:
        by_seed.setdefault(info.params["seed"], []).append((info, glb))
    for twins in by_seed.values():
        ref = _mesh(twins[0][1])
        for _, glb in twins[1:]:
            other = _mesh(glb)  # same seed, whatever batch it landed in: the same shape
            np.testing.assert_array_equal(other.faces, ref.faces)
            np.testing.assert_allclose(other.vertices, ref.vertices, rtol=0, atol=1e-5)


def test_every_awkward_file_ends_cleanly(stack: Any, awkward_dir: Path) -> None:
    worker = stack.workers[0]
    files = sorted(p for p in awkward_dir.iterdir() if p.is_file())
    submitted: dict[str, str] = {}
    with httpx.Client(base_url=stack.url, timeout=30) as http:
        for path in files:
            upload = {"file": (path.name, path.read_bytes())}
            # noise='seed': this sweeps the upload path; with the default (the input's own x_T) a
            # degenerate input comes back as its own, often empty, surface
            resp = http.post("/v1/invert", files=upload, data={"steps": "1", "refine_steps": "0", "noise": "seed"})
            assert resp.status_code in (202, 400, 413, 415, 422), (path.name, resp.status_code, resp.text)
            if resp.status_code == 202:
                submitted[path.name] = resp.json()["job_id"]
            else:
                assert resp.json()["error_type"] and resp.json()["error"], path.name
        deadline = time.monotonic() + 900  # a hang guard: ~120 uploads through one worker
        pending = dict(submitted)
        outcomes: dict[str, dict[str, Any]] = {}
        while pending and time.monotonic() < deadline:
            for name, job_id in list(pending.items()):
                info = http.get(f"/v1/jobs/{job_id}").json()
                if info["status"] in ("succeeded", "failed", "canceled"):
                    outcomes[name] = info
                    del pending[name]
            time.sleep(0.5)
    assert not pending, f"hung jobs: {sorted(pending)}"
    for name, info in outcomes.items():
        if info["status"] == "failed":
            error = info["error"]
            assert error["error_type"] in UPLOAD_ERRORS and error["error"], (name, error)
        else:
            assert info["status"] == "succeeded", (name, info)
    assert sum(i["status"] == "succeeded" for i in outcomes.values()) > len(outcomes) // 2
    assert worker.alive() and "ERROR wavediff" not in worker.log_text()
    assert stack.workers == [worker]  # one worker did them all, and is still ready
    stack.wait_ready(1, timeout=5)


def test_unknown_job_through_the_sdk(client: Client) -> None:
    with pytest.raises(JobNotFound):
        client.job("A" * 22).status()


def test_many_sdk_clients_at_once(stack: Any) -> None:
    """Sync clients from threads (the way a web backend would call the API)."""
    def one(seed: int) -> int:
        with Client(stack.url) as c:
            return len(c.generate(seed=seed, steps=1).wait(timeout=120, progress=False).results)

    with ThreadPoolExecutor(4) as pool:
        assert list(pool.map(one, range(4))) == [1, 1, 1, 1]
