"""The SDK's formats: workers store GLB and each job's own format; another format is converted on the
client from the GLB (with trimesh), and without trimesh the server's error says how to get it."""

from __future__ import annotations

import asyncio
import io
import sys
from pathlib import Path

import httpx
import pytest
import trimesh

from wavediff.client.errors import ResultNotFound
from wavediff.client.formats import sniff_format
from wavediff.client.sdk import AsyncClient, AsyncJob, Client, Job

BOX = trimesh.creation.box(extents=(1.0, 0.5, 0.25))
NOT_STORED = "format 'obj' was not stored for this job; available: glb"


def _answer(request: httpx.Request) -> httpx.Response:
    """Shape 0 of job j1 exists, stored as GLB only."""
    fmt = request.url.params.get("format", "glb")
    if request.url.path != "/v1/jobs/j1/results/0":
        return httpx.Response(404, json={"error": "no shape 5 in this job", "error_type": "result_not_found"})
    if fmt != "glb":
        return httpx.Response(404, json={"error": NOT_STORED.replace("obj", fmt), "error_type": "result_not_found"})
    return httpx.Response(200, content=BOX.export(file_type="glb"), headers={"content-type": "model/gltf-binary"})


def test_a_format_the_workers_did_not_store_is_converted_from_the_glb(tmp_path: Path) -> None:
    with Client("http://api", transport=httpx.MockTransport(_answer)) as c:
        job = Job(c, "j1", "glb")
        obj = job.result(0, "obj")
        assert sniff_format(obj) == "obj"
        back = trimesh.load(io.BytesIO(obj), file_type="obj", force="mesh")
        assert len(back.faces) == len(BOX.faces) and abs(back.volume - BOX.volume) < 1e-6
        assert sniff_format(job.save(tmp_path / "box.stl").read_bytes()) == "stl"
        assert job.result(0)[:4] == b"glTF"  # the stored format as it is
        with pytest.raises(ResultNotFound, match="no shape 5"):  # a missing shape stays an error
            job.result(5, "obj")


def test_the_async_job_converts_too() -> None:
    async def main() -> bytes:
        async with AsyncClient("http://api", transport=httpx.MockTransport(_answer)) as c:
            return await AsyncJob(c, "j1", "glb").result(0, "ply")

    assert sniff_format(asyncio.run(main())) == "ply"


def test_without_trimesh_the_server_s_error_stands(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "trimesh", None)  # import trimesh raises ImportError
    with Client("http://api", transport=httpx.MockTransport(_answer)) as c, \
            pytest.raises(ResultNotFound, match="available: glb"):
        Job(c, "j1", "glb").result(0, "obj")
