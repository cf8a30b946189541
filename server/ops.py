"""Operational routes: liveness, readiness, metrics (outside /v1 and outside API-key auth, as
orchestrators and scrapers expect)."""

from __future__ import annotations

from fastapi import APIRouter, Query, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST

from wavediff.client.errors import NotReady
from wavediff.server.catalog import Catalog
from wavediff.server.deps import settings_of, store_of
from wavediff.server.metrics import render

router = APIRouter(tags=["operations"])


@router.get("/healthz", summary="The API process is alive")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", summary="Redis reachable and a live worker has its model loaded (per model)",
            responses={503: {"description": "not ready"}, 404: {"description": "unknown model"}})
async def readyz(request: Request, model: str | None = Query(None, description=(
        "Ready only when this model has a ready worker (default: when any model has one).")),
        workers: bool = Query(True, description=(
            "false: ready once Redis answers, whatever the workers (an API pod's readiness probe where workers "
            "scale to zero: jobs must reach the queue for the autoscaler to start any)."))) -> dict[str, object]:
    """Readiness of each known model (``models``: name -> ``{ready, workers}``); 503 ``not_ready`` while no
    model (or not ``model``) has a live worker with the model loaded, unless ``workers=false``."""
    store = store_of(request)
    await store.ping()  # a RedisError here answers 503 redis_unavailable
    catalog = await Catalog.load(store, settings_of(request))
    ready = catalog.ready_workers()
    names = sorted(catalog.known | set(ready))
    models = {name: {"ready": ready[name] > 0, "workers": ready[name]} for name in names}
    if not workers:
        return {"status": "ready", "workers": sum(ready.values()), "models": models}
    if model is not None:
        catalog.resolve(model)  # 404 model_not_found for a model the deployment does not know
        if not ready[model]:
            raise NotReady(f"no live worker has model {model!r} loaded")
    elif not ready:
        raise NotReady(f"no live worker has a model loaded ({len(catalog.workers)} starting or stopping)")
    return {"status": "ready", "workers": sum(ready.values()), "models": models}


@router.get("/metrics", summary="Prometheus metrics of the whole fleet", response_class=Response)
async def metrics(request: Request) -> Response:
    store = store_of(request)
    catalog = await Catalog.load(store, settings_of(request), workers=False)
    default = catalog.default()
    models = catalog.known | ({default} if default else set())
    return Response(render(await store.metrics(models)), media_type=CONTENT_TYPE_LATEST)
