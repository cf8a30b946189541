"""Per-model routing without a model loaded: the catalog's default and known models, the API's model checks
(404 / 422), per-model streams, positions, waiting_for_worker, /v1/models, /readyz and /metrics per model,
the worker's own handle check, and the SDK's default model. Real private redis-server; the worker's part
is played by a JobQueue (or by the worker loop on a stand-in pipeline that never samples)."""

from __future__ import annotations

import json
import secrets
import warnings
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import pytest
import redis
import typer

from wavediff.client import AsyncClient, Client
from wavediff.client.contract import GenerateRequest, ModelCard
from wavediff.client.errors import ModelNotFound, ModelRequired
from wavediff.server.app import create_app
from wavediff.server.catalog import Catalog
from wavediff.server.cli import served_names
from wavediff.server.embedded import bundled_models
from wavediff.server.settings import ServerSettings
from wavediff.worker.protocol import DEFAULT_MODEL, Keys
from wavediff.worker.queue import JobQueue, StoredShape

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

pytest_plugins = ["service_fixtures"]

OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"
REGION = [{"min": [-1, -1, -1], "max": [1, 0, 1]}]


def card(name: str, reconstruct: tuple[str, ...] = ()) -> ModelCard:
    return ModelCard(name=name, version="1", preset="tiny", category="chair", resolution=32, levels=1,
                     coarse_size=12, detail_size=20, has_encoder=True, has_detail=True,
                     samplers=["ddpm", "ddim", "dpmsolver"], default_sampler="ddim",
                     sampler_steps={"ddpm": 100, "ddim": 4, "dpmsolver": 20}, reconstruct=list(reconstruct))


class Deployment:
    """The API (TestClient) on a fresh namespace, and hand-played workers of any model."""

    def __init__(self, url: str, **settings: Any) -> None:
        self.settings = ServerSettings(redis_url=url, namespace=f"r{secrets.token_hex(4)}", **settings)
        self.api = TestClient(create_app(self.settings), raise_server_exceptions=False)
        self.api.__enter__()
        self.redis = redis.Redis.from_url(url)
        self.keys = Keys(self.settings.namespace)

    def queue(self, model: str) -> JobQueue:
        q = JobQueue(self.redis, self.keys, model)
        q.ensure_group()
        return q

    def worker(self, worker_id: str, model: str, state: str = "ready", reconstruct: tuple[str, ...] = ()) -> None:
        """A heartbeat of a worker of ``model`` (as the worker loop sends it)."""
        c = card(model, reconstruct).model_dump_json()
        self.queue(model).heartbeat(worker_id, {"state": state, "device": "cpu", "card": c}, [], 60_000, card=c)

    def post(self, path: str, **body: Any) -> httpx.Response:
        return self.api.post(path, json=body)

    def info(self, job_id: str) -> dict[str, Any]:
        return self.api.get(f"/v1/jobs/{job_id}").json()

    def close(self) -> None:
        self.api.__exit__(None, None, None)
        self.redis.close()


@pytest.fixture
def deploy(redis_server: Any) -> Iterator[Any]:
    made: list[Deployment] = []

    def make(**settings: Any) -> Deployment:
        made.append(Deployment(redis_server.url, **settings))
        return made[-1]

    yield make
    for d in made:
        d.close()


def assert_error(resp: httpx.Response, status: int, error_type: str) -> None:
    assert resp.status_code == status, resp.text
    body = resp.json()
    assert set(body) == {"error", "error_type"} and body["error_type"] == error_type and body["error"], body


# --- the catalog -----------------------------------------------------------------------------------


def test_the_default_model_rules() -> None:
    nothing = Catalog({})
    assert nothing.default() == DEFAULT_MODEL and nothing.resolve(None) == DEFAULT_MODEL
    assert nothing.resolve(DEFAULT_MODEL) == DEFAULT_MODEL  # jobs wait for the bundled default's worker
    with pytest.raises(ModelNotFound) as missing:
        nothing.resolve("tiny")
    assert missing.value.status_code == 404 and missing.value.error_type == "model_not_found"
    only = Catalog({"tiny": card("tiny")})
    assert only.resolve(None) == "tiny"
    with pytest.raises(ModelNotFound):
        only.resolve(DEFAULT_MODEL)  # with a model known, the bundled name is just another unknown model
    two = Catalog({"a": card("a")}, configured=("b",))
    assert two.known == {"a", "b"} and two.default() is None and two.resolve("b") == "b"
    with pytest.raises(ModelRequired) as required:
        two.resolve(None)
    assert required.value.status_code == 422 and "a, b" in str(required.value)
    assert Catalog({"a": card("a"), DEFAULT_MODEL: card(DEFAULT_MODEL)}).default() == DEFAULT_MODEL
    assert Catalog({"a": card("a")}, configured=("b",), configured_default="b").resolve(None) == "b"


def test_bundled_models_are_found_without_the_core() -> None:
    names = bundled_models()
    assert names and names[0] == DEFAULT_MODEL
    checkpoint = pytest.importorskip("wavediff.models.nn.checkpoint")
    assert checkpoint.BUNDLED.name == DEFAULT_MODEL
    on_disk = sorted(p.name for p in checkpoint.BUNDLED.parent.iterdir() if (p / "config.json").is_file())
    assert sorted(names) == on_disk


def test_a_model_value_is_a_bundled_name_or_a_folder(tmp_path: Path) -> None:
    runner = pytest.importorskip("wavediff.worker.runner")
    errors = pytest.importorskip("wavediff.models.errors")
    checkpoint = pytest.importorskip("wavediff.models.nn.checkpoint")
    assert runner.model_folder(None) == runner.model_folder(DEFAULT_MODEL) == checkpoint.BUNDLED
    (tmp_path / "mine").mkdir()
    assert runner.model_folder(str(tmp_path / "mine")) == tmp_path / "mine"
    with pytest.raises(errors.ModelNotFound, match=DEFAULT_MODEL):  # the message lists the bundled names
        runner.model_folder("no-such-model")


def test_serve_refuses_colliding_or_unusable_model_names() -> None:
    assert served_names(["chair", "/x/tiny-b"], None) == ["chair", "tiny-b"]
    with pytest.raises(typer.BadParameter, match="same name"):
        served_names(["/a/tiny", "/b/tiny"], None)
    with pytest.raises(typer.BadParameter, match="cannot name a model"):
        served_names(["/a/my model"], None)


# --- the API ---------------------------------------------------------------------------------------


def test_jobs_land_on_their_model_s_stream(deploy: Any) -> None:
    d = deploy(models=["tiny-a", "tiny-b"], default_model="tiny-a")
    a1 = d.post("/v1/generate", seed=1).json()["job_id"]  # no model: the default
    b1 = d.post("/v1/generate", seed=2, model="tiny-b").json()["job_id"]
    b2 = d.post("/generate", seed=3, model="tiny-b").json()["job_id"]  # the alias routes the same way
    inv = d.api.post("/v1/invert", files={"file": ("t.obj", OBJ)}, data={"model": "tiny-b", "steps": "2"})
    assert inv.status_code == 202, inv.text
    b3 = inv.json()["job_id"]
    assert [d.info(j)["model"] for j in (a1, b1, b2, b3)] == ["tiny-a", "tiny-b", "tiny-b", "tiny-b"]
    assert d.info(a1)["params"]["model"] == "tiny-a"  # resolved once, at submission
    assert [d.info(j)["queue_position"] for j in (a1, b1, b2, b3)] == [0, 0, 1, 2]  # per model
    assert all(d.info(j)["waiting_for_worker"] for j in (a1, b1))  # no worker of either model yet
    assert [x.job_id for x in d.queue("tiny-b").read("wb", 8, 100)] == [b1, b2, b3]
    assert [x.job_id for x in d.queue("tiny-a").read("wa", 8, 100)] == [a1]
    assert_error(d.post("/v1/generate", model="tiny-c"), 404, "model_not_found")
    assert_error(d.post("/generate", model="tiny-c"), 404, "model_not_found")
    assert_error(d.api.post("/v1/invert", files={"file": ("t.obj", OBJ)}, data={"model": "zz"}), 404,
                 "model_not_found")
    assert_error(d.post("/v1/generate", model="a:b"), 422, "validation_error")  # never a Redis key part
    canceled = d.api.delete(f"/v1/jobs/{b1}")
    assert canceled.status_code == 200 and canceled.json()["status"] == "canceled"
    assert d.info(b2)["queue_position"] == 0  # the canceled job left its model's queue


def test_several_models_and_no_default_need_a_name(deploy: Any) -> None:
    d = deploy(models=["tiny-a", "tiny-b"])
    assert_error(d.post("/v1/generate"), 422, "model_required")
    assert d.post("/v1/generate", model="tiny-b").status_code == 202
    assert d.api.get("/v1/models").json() == {"models": [], "default": None}  # known, never announced


def test_workers_announce_models_that_stay_listed(deploy: Any) -> None:
    d = deploy()
    assert_error(d.api.get("/readyz"), 503, "not_ready")
    d.worker("wa", "tiny-a")
    listing = d.api.get("/v1/models").json()
    assert listing["default"] == "tiny-a"  # the only known model
    (entry,) = listing["models"]
    assert entry["name"] == "tiny-a" and entry["workers"] == 1 and entry["devices"] == ["cpu"] and entry["default"]
    assert entry["sampler_steps"]["ddim"] == 4 and entry["has_encoder"] and entry["resolution"] == 32
    job = d.post("/v1/generate", seed=1).json()["job_id"]
    assert d.info(job)["model"] == "tiny-a" and not d.info(job)["waiting_for_worker"]
    d.worker("wb", "tiny-b", state="loading")
    assert_error(d.post("/v1/generate"), 422, "model_required")  # two models now, and no default
    d.queue("tiny-a").deregister("wa")  # its worker went away
    assert d.info(job)["waiting_for_worker"] and d.info(job)["queue_position"] == 0
    assert_error(d.api.get("/readyz"), 503, "not_ready")  # tiny-b is still loading
    d.worker("wb", "tiny-b")
    ready = d.api.get("/readyz").json()
    assert ready["workers"] == 1
    assert ready["models"] == {"tiny-a": {"ready": False, "workers": 0}, "tiny-b": {"ready": True, "workers": 1}}
    assert d.api.get("/readyz?model=tiny-b").status_code == 200
    assert_error(d.api.get("/readyz?model=tiny-a"), 503, "not_ready")
    assert_error(d.api.get("/readyz?model=tiny-z"), 404, "model_not_found")
    models = {m["name"]: m["workers"] for m in d.api.get("/v1/models").json()["models"]}
    assert models == {"tiny-a": 0, "tiny-b": 1}  # tiny-a stays listed with no worker
    metrics = d.api.get("/metrics").text
    assert 'wavediff_queue_depth{model="tiny-a"} 1.0' in metrics
    assert 'wavediff_queue_depth{model="tiny-b"} 0.0' in metrics
    assert 'wavediff_jobs_total{model="tiny-a",status="submitted",type="generate"} 1.0' in metrics
    assert 'wavediff_workers{model="tiny-b",state="ready"} 1.0' in metrics
    assert 'wavediff_workers{model="tiny-a",state="ready"} 0.0' in metrics


def _finished(d: Deployment, model: str) -> str:
    """A generate job of ``model`` run 'by its worker', with a latent: a handle ``{id}.0``."""
    job_id = d.post("/v1/generate", seed=1, model=model).json()["job_id"]
    q = d.queue(model)
    (x,) = [x for x in q.read("w", 64, 100) if x.job_id == job_id]
    q.start(x, "w", 3)
    q.finish(x, "w", [StoredShape({"glb": b"glTF"}, b"npz", {"seed": 1})], timings={}, batch_size=1,
             result_ttl=60, job_ttl=60)
    return job_id


def test_a_handle_of_another_model_is_refused_at_submission(deploy: Any) -> None:
    d = deploy(models=["tiny-a", "tiny-b"], default_model="tiny-a")
    job_id = _finished(d, "tiny-a")
    assert d.info(job_id)["results"][0]["model"] == "tiny-a"
    body = {"b": {"seed": 2}, "region": REGION, "steps": 4, "delta_t": 2}
    assert_error(d.post("/v1/part-replace", a={"handle": f"{job_id}.0"}, model="tiny-b", **body), 422,
                 "handle_model_mismatch")
    assert_error(d.post("/v1/interpolate", a={"seed": 1}, b={"handle": f"{job_id}.0"}, alphas=[0.5],
                        model="tiny-b"), 422, "handle_model_mismatch")
    assert d.post("/v1/part-replace", a={"handle": f"{job_id}.0"}, **body).status_code == 202  # tiny-a: its own


def test_the_worker_checks_handles_again(deploy: Any, redis_server: Any) -> None:
    """A job that reached a worker with another model's handle (here stored past the API's check) fails as
    handle_model_mismatch, and never samples (the stand-in pipeline could not)."""
    from wavediff.worker.service import Worker
    from wavediff.worker.settings import WorkerSettings

    d = deploy(models=["tiny-a", "tiny-b"], default_model="tiny-a")
    job_id = _finished(d, "tiny-a")
    bad = secrets.token_urlsafe(16)
    params = {"a": {"handle": f"{job_id}.0"}, "b": {"seed": 2}, "region": REGION, "steps": 4, "delta_t": 2,
              "seed": 1, "model": "tiny-b"}
    d.redis.hset(d.keys.job(bad), mapping={"id": bad, "type": "part-replace", "status": "queued",
                                           "params": json.dumps(params), "created_at": "1", "model": "tiny-b"})
    d.redis.xadd(d.keys.stream("tiny-b"), {"job": bad})
    settings = WorkerSettings(redis_url=redis_server.url, namespace=d.settings.namespace, poll_ms=100).validated()
    worker = Worker(settings, pipeline=SimpleNamespace(card=card("tiny-b")))
    worker.queue.ensure_group()
    worker._tick()  # one turn of the loop: read, prepare, start, fail
    info = d.info(bad)
    assert info["status"] == "failed" and info["error"]["error_type"] == "handle_model_mismatch", info
    assert "tiny-a" in info["error"]["error"]


# --- the SDK ---------------------------------------------------------------------------------------


def _recording() -> tuple[list[httpx.Request], Any]:
    seen: list[httpx.Request] = []

    def answer(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(202, json={"job_id": "J" * 22, "status": "queued", "status_url": "/v1/jobs/x"})

    return seen, answer


def test_the_client_s_default_model_and_per_call_models(tmp_path: Path) -> None:
    seen, answer = _recording()
    mesh = tmp_path / "t.obj"
    mesh.write_bytes(OBJ)
    with Client("http://api", transport=httpx.MockTransport(answer), model="tiny-b") as c:
        c.generate(seed=1)
        c.generate(seed=1, model="tiny-a")
        c.interpolate(1, 2, [0.5])
        c.part_regenerate(1, REGION, model="tiny-a", steps=4, delta_t=2)
        c.invert(mesh, refine_steps=0)
        c.submit("generate", GenerateRequest(seed=3))
    with Client("http://api", transport=httpx.MockTransport(answer)) as plain:
        plain.generate(seed=1)
    bodies = [json.loads(r.content) for r in seen if r.url.path != "/v1/invert"]
    assert [b.get("model") for b in bodies] == ["tiny-b", "tiny-a", "tiny-b", "tiny-a", "tiny-b", None]
    (upload,) = [r for r in seen if r.url.path == "/v1/invert"]
    assert b'name="model"\r\n\r\ntiny-b' in upload.content


def test_the_async_client_s_default_model() -> None:
    import asyncio

    seen, answer = _recording()

    async def main() -> None:
        async with AsyncClient("http://api", transport=httpx.MockTransport(answer), model="tiny-b") as c:
            await c.generate(seed=1)
            await c.part_replace(1, 2, REGION, model="tiny-a", steps=4, delta_t=2)
            await c.invert(OBJ, refine_steps=0, model="tiny-a")

    asyncio.run(main())
    assert [json.loads(r.content).get("model") for r in seen[:2]] == ["tiny-b", "tiny-a"]
    assert b'name="model"\r\n\r\ntiny-a' in seen[2].content


def test_reconstruct_needs_a_model_with_that_input_kind(deploy: Any) -> None:
    import io

    import numpy as np
    from PIL import Image

    d = deploy()
    d.worker("wa", "tiny-a", reconstruct=("points",))
    d.worker("wb", "tiny-b")  # an older model: no reconstruction encoders
    buf = io.BytesIO()
    np.save(buf, np.random.default_rng(0).uniform(-1, 1, (300, 3)))
    png = io.BytesIO()
    Image.new("RGB", (64, 64), "white").save(png, "PNG")
    ok = d.api.post("/v1/reconstruct", files={"file": ("p.npy", buf.getvalue())}, data={"model": "tiny-a"})
    assert ok.status_code == 202, ok.text
    assert d.info(ok.json()["job_id"])["params"]["input_kind"] == "points"
    no_image = d.api.post("/v1/reconstruct", files={"file": ("v.png", png.getvalue())}, data={"model": "tiny-a"})
    assert_error(no_image, 422, "invalid_request")
    assert "cannot reconstruct from an image (input kinds: points)" in no_image.json()["error"]
    none = d.api.post("/v1/reconstruct", files={"file": ("p.npy", buf.getvalue())}, data={"model": "tiny-b"})
    assert_error(none, 422, "invalid_request")
    assert "(input kinds: none)" in none.json()["error"]
    assert d.api.get("/v1/models").json()["models"][0]["reconstruct"] == ["points"]


def test_a_redis_error_between_taking_and_buffering_a_job_does_not_strand_it(deploy: Any, redis_server: Any) -> None:
    """The chaos soak's stuck job: Redis died after a worker read an entry and before it buffered the job. The
    entry must leave the worker's heartbeat, so that it goes idle and is reclaimed, not stay queued for ever."""
    from unittest import mock

    from wavediff.worker.service import Worker
    from wavediff.worker.settings import WorkerSettings

    d = deploy(models=["tiny-a"])
    job = d.post("/v1/generate", seed=1, model="tiny-a").json()["job_id"]
    settings = WorkerSettings(redis_url=redis_server.url, namespace=d.settings.namespace, poll_ms=100).validated()
    worker = Worker(settings, pipeline=SimpleNamespace(card=card("tiny-a")))
    worker.queue.ensure_group()
    with mock.patch.object(worker.queue, "get", side_effect=redis.ConnectionError("Connection reset by peer")):
        assert worker._turn(0.01) == 0.02  # the loop backs off
    assert worker._held == {} and not worker._buffer  # no longer heartbeaten: reclaimable once idle
    pending = d.redis.xpending(d.keys.stream("tiny-a"), "workers")
    assert pending["pending"] == 1 and d.info(job)["status"] == "queued"
    assert [x.job_id for x in worker.queue.reclaim(worker.id, min_idle_ms=0)] == [job]
