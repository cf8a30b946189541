"""Two models end to end: a private redis-server, the API under uvicorn, and two worker processes serving two
different tiny models (``tiny`` and ``tiny-b``: the same preset, other weights). Jobs land on their model's
worker; killing one model's worker (SIGKILL) leaves the other's jobs running while the dead model's wait,
visibly, until a worker of it is back; unknown models, a missing model and another model's handles are
refused at submission. Two sampling steps per job."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from wavediff.client import Client, JobStatus
from wavediff.client.errors import HandleModelMismatch, ModelNotFound, ModelRequired

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow

REGION = [{"min": [-1, -1, -1], "max": [1, 0, 1]}]
WAIT = {"timeout": 120, "progress": False}
STORED = ["--formats", "glb"]


@pytest.fixture(scope="module")
def stack(make_stack: Any, tiny_model_b: Path) -> Any:
    s = make_stack()
    s.add_worker(args=[*s.fast_worker_args, *STORED], wait=False)  # tiny
    s.add_worker(args=[*s.fast_worker_args, *STORED], wait=False, model=tiny_model_b)  # tiny-b
    s.wait_ready(1, model="tiny")
    s.wait_ready(1, model="tiny-b")
    return s


@pytest.fixture
def a(stack: Any) -> Iterator[Client]:
    with Client(stack.url, timeout=30, model="tiny") as c:
        yield c


@pytest.fixture
def b(stack: Any) -> Iterator[Client]:
    with Client(stack.url, timeout=30, model="tiny-b") as c:
        yield c


def test_jobs_land_on_their_model_s_worker(stack: Any, a: Client, b: Client) -> None:
    worker_a, worker_b = stack.workers
    listing = {m.name: m for m in a.models()}
    assert set(listing) == {"tiny", "tiny-b"} and all(m.workers == 1 and m.has_encoder for m in listing.values())
    assert a.ready()["models"] == {"tiny": {"ready": True, "workers": 1}, "tiny-b": {"ready": True, "workers": 1}}
    jobs = [a.generate(seed=5, steps=2), b.generate(seed=5, steps=2), a.generate(seed=6, steps=2, model="tiny-b")]
    infos = [j.wait(**WAIT) for j in jobs]
    assert [i.model for i in infos] == ["tiny", "tiny-b", "tiny-b"]
    assert [i.results[0].model for i in infos] == ["tiny", "tiny-b", "tiny-b"]  # written by the worker
    assert [stack.worker_by_id(i.worker) for i in infos] == [worker_a, worker_b, worker_b]
    assert jobs[0].result() != jobs[1].result()  # one seed, two models' weights: two shapes
    with httpx.Client(base_url=stack.url) as http:  # the unversioned alias routes the same way
        made = http.post("/generate", json={"seed": 7, "steps": 2, "model": "tiny-b"})
        assert made.status_code == 202, made.text
        assert b.job(made.json()["job_id"]).wait(**WAIT).results[0].model == "tiny-b"
    metrics = httpx.get(f"{stack.url}/metrics").text
    assert 'wavediff_jobs_total{model="tiny-b",status="succeeded",type="generate"} 3.0' in metrics
    assert 'wavediff_jobs_total{model="tiny",status="succeeded",type="generate"} 1.0' in metrics


def test_refusals_at_submission(stack: Any, a: Client, b: Client) -> None:
    with Client(stack.url) as anonymous, pytest.raises(ModelRequired) as required:
        anonymous.generate(seed=1, steps=2)  # two models and no default: a job names its model
    assert required.value.status_code == 422
    with pytest.raises(ModelNotFound) as unknown:
        a.generate(seed=1, steps=2, model="tiny-z")
    assert unknown.value.status_code == 404
    made = a.generate(seed=3, steps=2)
    made.wait(**WAIT)
    with pytest.raises(HandleModelMismatch) as mismatch:
        b.part_replace(made, 2, REGION, steps=2, delta_t=1, harmonize=1)
    assert mismatch.value.status_code == 422 and "tiny" in str(mismatch.value)


def test_killing_one_model_s_worker_leaves_the_other_running(stack: Any, a: Client, b: Client) -> None:
    worker_a, worker_b = stack.workers[:2]
    worker_a.kill9()
    stack.wait_until(lambda: a.ready()["models"]["tiny"]["workers"] == 0, 10, "tiny's heartbeat to lapse")
    stranded = a.generate(seed=8, steps=2)  # accepted: tiny is known, and waits for a worker
    info = stranded.status()
    assert info.status is JobStatus.queued and info.waiting_for_worker and info.queue_position == 0
    done = [b.generate(seed=s, steps=2) for s in (11, 12, 13)]
    assert all(j.wait(**WAIT).status is JobStatus.succeeded for j in done)  # tiny-b never stalled
    assert stranded.status().waiting_for_worker
    assert {m.name: m.workers for m in a.models()} == {"tiny": 0, "tiny-b": 1}  # tiny stays listed
    assert 'wavediff_queue_depth{model="tiny"} 1.0' in httpx.get(f"{stack.url}/metrics").text
    revived = stack.add_worker(args=[*stack.fast_worker_args, *STORED], wait=False)
    stack.wait_ready(1, model="tiny")
    info = stranded.wait(**WAIT)  # the waiting job runs on the new worker of its model
    assert info.model == "tiny" and stack.worker_by_id(info.worker) is revived and worker_b.alive()
