"""``up`` and ``frame`` through the real service (issue 37 §2-§3): a z-up mesh in millimetres, far from the
origin, uploaded with up=+z comes back where it was with frame=input, and the record's 4×4 maps it onto the
model frame, where the frame=model result of the same job is; chamfer and shape code do not depend on the
frame; a point cloud does the same through /v1/reconstruct; bad values are a 422 before anything is queued.

The API-only checks run on an in-process API (no worker); the rest on a private redis-server, the API
under uvicorn and one worker of the tiny random model, with tiny steps and fixed seeds, waiting on job
states only.
"""

from __future__ import annotations

import base64
import io
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from wavediff.client import Client, JobStatus

pytest_plugins = ["service_fixtures"]
trimesh = pytest.importorskip("trimesh")

# (x, y, z) of a y-up shape written z up, as CAD tools write it: the inverse of up=+z's rotation
Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
JOB = {"seed": 3, "steps": 2, "inversion_iters": 0, "mesh_upsample": 1}


def z_up_chair() -> Any:
    """A procedural chair (y up, front +z) as a z-up CAD file would hold it: in millimetres, 250 mm tall
    along z, its corner 2 m from the origin."""
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.representation.meshing import volume_to_mesh

    chair = volume_to_mesh(make_shape("chair", 4).tsdf(32))
    placed = np.eye(4)
    placed[:3, :3] = Z_UP * 250.0 / 1.8
    placed[:3, 3] = (1500.0, -2000.0, 300.0)
    return chair.apply_transform(placed)


def homogeneous(matrix: Any, points: np.ndarray) -> np.ndarray:
    return (np.c_[points, np.ones(len(points))] @ np.asarray(matrix, dtype=np.float64).T)[:, :3]


def glb_mesh(data: bytes) -> Any:
    return trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)


# --- the API alone: validation at submission --------------------------------------------------------


OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def assert_error(resp: Any, status: int, error_type: str) -> dict[str, str]:
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"error", "error_type"} and body["error_type"] == error_type, body
    return body


def test_up_and_frame_are_checked_at_submission(make_client: Any) -> None:
    from PIL import Image

    c = make_client()
    for route, data in (("/v1/invert", OBJ), ("/v1/reconstruct", np.random.default_rng(0).uniform(size=(400, 3)))):
        if not isinstance(data, bytes):
            buf = io.BytesIO()
            np.save(buf, data)
            data = buf.getvalue()
        for bad in ({"up": "z"}, {"up": "+Z"}, {"up": "up"}, {"frame": "world"},
                    *([{"up": "auto"}] if route == "/v1/reconstruct" else [])):  # auto reads meshes only
            body = assert_error(c.post(route, files={"file": ("f", data)}, data=bad), 422, "validation_error")
            assert next(iter(bad)) in body["error"]
        ok = c.post(route, files={"file": ("f", data)}, data={"up": "-x", "frame": "model"})
        assert ok.status_code == 202, ok.text
        params = c.get(ok.json()["status_url"]).json()["params"]
        assert params["up"] == "-x" and params["frame"] == "model"
    image = io.BytesIO()
    Image.new("RGB", (64, 64), "white").save(image, "PNG")
    body = assert_error(c.post("/v1/reconstruct", files={"file": ("v.png", image.getvalue())}, data={"up": "+z"}),
                        422, "validation_error")
    assert "an image has no up axis" in body["error"]
    assert c.post("/v1/reconstruct", files={"file": ("v.png", image.getvalue())}).status_code == 202  # +y: fine
    mesh = base64.b64encode(OBJ).decode()
    bad_source = {"a": {"mesh": mesh, "up": "z"}, "b": {"seed": 1}, "alphas": [0.5]}
    assert_error(c.post("/v1/interpolate", json=bad_source), 422, "validation_error")
    good = c.post("/v1/interpolate", json={**bad_source, "a": {"mesh": mesh, "up": "+z"}})
    assert good.status_code == 202, good.text
    assert c.get(good.json()["status_url"]).json()["params"]["a"]["up"] == "+z"  # kept beside the blob ref


# --- the whole service -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stack(make_stack: Any) -> Any:
    s = make_stack()
    s.add_worker(args=s.fast_worker_args)
    return s


@pytest.fixture
def client(stack: Any) -> Iterator[Client]:
    with Client(stack.url, timeout=30) as c:
        yield c


@pytest.mark.slow
def test_a_z_up_upload_comes_back_where_it_was(client: Client, stack: Any) -> None:
    import httpx

    chair = z_up_chair()
    upload = chair.export(file_type="stl")  # a CAD tool's file: binary STL, z up, millimetres
    for bad in ({"up": "z"}, {"frame": "world"}):  # the served API refuses them before queuing anything
        assert_error(httpx.post(f"{stack.url}/v1/invert", files={"file": ("c.stl", upload)}, data=bad, timeout=30),
                     422, "validation_error")
    jobs = {frame: client.invert(upload, up="+z", frame=frame, **JOB) for frame in ("input", "model")}
    infos = {frame: job.wait(timeout=120, progress=False) for frame, job in jobs.items()}
    results = {frame: info.results[0] for frame, info in infos.items()}
    assert all(info.status is JobStatus.succeeded for info in infos.values())
    assert infos["input"].params["up"] == "+z" and infos["input"].params["frame"] == "input"
    assert results["input"].frame == "input" and results["model"].frame == "model"
    matrix = np.array(results["input"].model_from_input)
    np.testing.assert_array_equal(matrix, np.array(results["model"].model_from_input))  # recorded either way

    # M takes the upload onto the model frame: centred, longest side 1.8, and the file's z is the model's y
    model_upload = homogeneous(matrix, chair.vertices)
    lo, hi = model_upload.min(axis=0), model_upload.max(axis=0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)
    assert (hi - lo).max() == pytest.approx(1.8)
    assert (hi - lo)[1] == pytest.approx(chair.extents[2] * 1.8 / chair.extents.max())

    # the input-frame result overlays the upload: it is the model-frame result mapped by M^-1, and M maps it back
    in_input, in_model = glb_mesh(jobs["input"].result()), glb_mesh(jobs["model"].result())
    np.testing.assert_array_equal(in_input.faces, in_model.faces)
    size = float(chair.extents.max())
    np.testing.assert_allclose(homogeneous(matrix, in_input.vertices), in_model.vertices, atol=1e-5)
    back = homogeneous(np.linalg.inv(matrix), in_model.vertices)
    np.testing.assert_allclose(in_input.vertices, back, atol=1e-5 * size)
    assert np.abs(homogeneous(matrix, in_input.vertices)).max() <= 1.0 + 1e-5  # inside the model's [-1, 1]^3
    centre = chair.bounds.mean(axis=0)
    assert np.abs(in_input.bounds.mean(axis=0) - centre).max() < 0.15 * size  # where the upload is, not at 0
    assert in_input.extents.max() <= size / 0.9 * (1 + 1e-5) and in_input.extents.max() > 0.5 * size  # its units

    # the job's own measure and its shape code live in the model frame, whatever frame the mesh is in
    assert results["input"].chamfer == results["model"].chamfer
    assert jobs["input"].latent() == jobs["model"].latent()


@pytest.mark.slow
@pytest.mark.slow
def test_up_auto_reads_the_upload_with_the_up_it_chose(client: Client) -> None:
    """up=auto scores the six ups and reads the upload with the best: its result is the one an explicit job with
    that up gives (same 4×4, same mesh), and records the choice and the six scores. (The tiny random model's
    choice itself means nothing; benchmarks/bench_auto_up.py measures it on real chairs.)"""
    upload = z_up_chair().export(file_type="stl")
    auto = client.invert(upload, up="auto", frame="model", **JOB).wait(timeout=120, progress=False)
    assert auto.status is JobStatus.succeeded, auto
    chosen = auto.results[0]
    assert chosen.up in {"+y", "-y", "+x", "-x", "+z", "-z"} and set(chosen.up_scores or {}) == {
        "+y", "-y", "+x", "-x", "+z", "-z"}
    assert chosen.up_scores[chosen.up] == min(chosen.up_scores.values())
    explicit = client.invert(upload, up=chosen.up, frame="model", **JOB).wait(timeout=120, progress=False)
    np.testing.assert_allclose(np.array(chosen.model_from_input), np.array(explicit.results[0].model_from_input),
                               atol=1e-9)
    assert explicit.results[0].up == chosen.up and explicit.results[0].up_scores is None
    assert chosen.chamfer == pytest.approx(explicit.results[0].chamfer, rel=1e-5)


def test_a_z_up_point_cloud_reconstructs_where_it_was(client: Client) -> None:
    from wavediff.models.evaluation.sampling import sample_surface

    chair = z_up_chair()
    cloud = np.asarray(sample_surface(chair, 2048, seed=0), dtype=np.float64)
    buf = io.BytesIO()
    np.save(buf, cloud)
    job = client.reconstruct(buf.getvalue(), up="+z", seed=2, steps=2)
    result = job.wait(timeout=120, progress=False).results[0]
    assert result.frame == "input" and result.model_from_input is not None
    matrix = np.array(result.model_from_input)
    model_cloud = homogeneous(matrix, cloud)
    np.testing.assert_allclose((model_cloud.min(axis=0) + model_cloud.max(axis=0)) / 2, 0.0, atol=1e-6)
    assert np.ptp(model_cloud, axis=0)[1] == pytest.approx(np.ptp(cloud, axis=0)[2] * 1.8 / np.ptp(cloud, axis=0).max())
    mesh = glb_mesh(job.result())
    assert np.abs(homogeneous(matrix, mesh.vertices)).max() <= 1.0 + 1e-5
    assert np.abs(mesh.bounds.mean(axis=0) - chair.bounds.mean(axis=0)).max() < 0.15 * float(chair.extents.max())


@pytest.mark.slow
def test_an_inline_mesh_source_takes_its_up_axis(client: Client) -> None:
    """A manipulation source uploaded z up with up=+z is encoded upright: the same shape code as the
    y-up original (the TSDF of the turned file equals the original's up to float32 rounding)."""
    from wavediff.client.sdk import mesh_source
    from wavediff.models.data.shapes.families import make_shape
    from wavediff.models.representation.meshing import volume_to_mesh

    upright = volume_to_mesh(make_shape("chair", 4).tsdf(32))
    z_up = upright.copy()
    placed = np.eye(4)
    placed[:3, :3] = Z_UP
    z_up.apply_transform(placed)
    jobs = [client.interpolate(mesh_source(m.export(file_type="ply"), refine_steps=0, up=up), 5, [0.0], steps=2, seed=1)
            for m, up in ((upright, "+y"), (z_up, "+z"))]
    infos = [job.wait(timeout=120, progress=False) for job in jobs]
    assert infos[1].params["a"]["up"] == "+z"
    a, b = (glb_mesh(job.result()) for job in jobs)
    assert len(a.faces) == len(b.faces)
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-4)  # alpha 0: source a itself, upright both times
