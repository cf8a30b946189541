"""Stored job records -> wire models (links are relative to the API root, so they survive proxies)."""

from __future__ import annotations

from typing import Any

from wavediff.client.contract import ErrorBody, JobInfo, Progress, ResultInfo
from wavediff.worker.protocol import JobRecord


def job_path(job_id: str) -> str:
    return f"/v1/jobs/{job_id}"


def _progress(p: dict[str, Any]) -> Progress:
    return Progress(stage=str(p.get("stage", "")), step=int(p.get("step", 0)), total=int(p.get("total", 0)))


def job_info(record: JobRecord, queue_position: int | None = None, waiting_for_worker: bool = False) -> JobInfo:
    base = job_path(record.id)
    results: list[ResultInfo] = []
    for meta in record.results:
        k = int(meta.get("index", len(results)))
        url = f"{base}/results/{k}"
        results.append(ResultInfo(
            index=k,
            url=url,
            formats={fmt: f"{url}?format={fmt}" for fmt in meta.get("formats", [])},
            latent_url=f"{url}/latent" if meta.get("latent") else None,
            handle=f"{record.id}.{k}" if meta.get("latent") else None,  # a stored latent is a reusable shape
            seed=meta.get("seed"),
            model=meta.get("model"),
            alpha=meta.get("alpha"),
            vertices=meta.get("vertices"),
            faces=meta.get("faces"),
            chamfer=meta.get("chamfer"),
            iso_level=meta.get("iso_level"),
            frame=meta.get("frame", "model"),  # results stored before frames existed are all model-frame
            model_from_input=meta.get("model_from_input"),
            up=meta.get("up"),
            up_scores=meta.get("up_scores"),
        ))
    progress = _progress(record.progress) if record.progress else None
    return JobInfo(
        id=record.id,
        type=record.type,
        status=record.status,
        model=record.model,
        created_at=record.created_at,
        started_at=record.started_at,
        finished_at=record.finished_at,
        queue_position=queue_position,
        waiting_for_worker=waiting_for_worker,
        progress=progress,
        stages=[_progress(p) for p in record.stages if isinstance(p, dict)],
        timings=record.timings,
        error=ErrorBody(**record.error) if record.error else None,
        params=record.params,
        attempts=record.attempts,
        batch_size=record.batch_size,
        worker=record.worker,
        cancel_requested=record.cancel_requested,
        results=results,
        result_url=f"{base}/result" if results else None,
        events_url=f"{base}/events",
        results_expire_at=record.results_expire_at,
    )
