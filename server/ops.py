"""Operational routes: liveness, readiness, metrics (outside /v1 and outside API-key auth, as
orchestrators and scrapers expect)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST

from wavediff.client.errors import NotReady
from wavediff.server.deps import store_of
from wavediff.server.metrics import render

router = APIRouter(tags=["operations"])


@router.get("/healthz", summary="The API process is alive")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", summary="Redis reachable and at least one live worker has its model loaded",
            responses={503: {"description": "not ready"}})
async def readyz(request: Request) -> dict[str, object]:
    store = store_of(request)
    await store.ping()  # a RedisError here answers 503 redis_unavailable
    workers = await store.live_workers()
    ready = [w for w in workers if w.get("state") == "ready"]
    if not ready:
        raise NotReady(f"no live worker has a model loaded ({len(workers)} starting or stopping)")
    return {"status": "ready", "workers": len(ready), "models": sorted({str(w.get("model")) for w in ready})}


@router.get("/metrics", summary="Prometheus metrics of the whole fleet", response_class=Response)
async def metrics(request: Request) -> Response:
    return Response(render(await store_of(request).metrics()), media_type=CONTENT_TYPE_LATEST)
