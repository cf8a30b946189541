"""Job runners: the registry of job types a worker executes, and the only module that touches the
numerical core (``models`` is imported inside the functions, so the worker loop stays light to test).

Adding a job type = its options model in ``client.contract.JOB_TYPES`` + one :class:`JobRunner` in
:data:`RUNNERS` (a ``run`` function, and a ``batch_key`` if jobs of that type can share a batch). The
manipulation types' numerical glue lives in :mod:`worker.manipulate`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from client.contract import (
    MANIPULATION_JOB_TYPES,
    GenerateRequest,
    InvertRequest,
    JobRequest,
    ManipulationRequest,
    NoiseChoice,
)
from client.formats import EXPORT_FORMATS
from worker.manipulate import manipulate, noise_steps
from worker.queue import StoredShape

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

    from models.codes import ShapeCode
    from models.pipeline import Pipeline

ProgressFn = Callable[[str, int, int], "bool | None"]


@dataclass
class JobInput:
    """One started job handed to a runner."""

    job_id: str
    request: JobRequest
    params: dict[str, Any]
    payload: bytes | None = None
    latents: dict[str, bytes | None] = field(default_factory=dict)  # handle -> .npy bytes (None: expired)


@dataclass
class JobOutput:
    shapes: list[StoredShape]
    timings: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RunOptions:
    """Worker-wide knobs a runner needs: shapes per sampling call and the formats to store."""

    max_batch: int = 8
    formats: tuple[str, ...] = EXPORT_FORMATS


RunFn = Callable[["Pipeline", list[JobInput], ProgressFn, RunOptions], list[JobOutput]]


def _not_batchable(request: JobRequest, info: dict[str, Any]) -> Hashable | None:
    return None


@dataclass(frozen=True)
class JobRunner:
    """``run(pipe, jobs, progress, options)`` returns one output per job, in order. ``batch_key``
    returns equal keys for jobs that may be sampled together, ``None`` for a job that runs alone."""

    run: RunFn
    batch_key: Callable[[JobRequest, dict[str, Any]], Hashable | None] = _not_batchable
    uses_upload: bool = False  # the job's input bytes are fetched from Redis for it


def load_pipeline(model: str | None, device: str = "cpu", detail_backend: str = "torch",
                  threads: int | None = None) -> Pipeline:
    """Load once per worker process; ``None`` is the bundled model. ``threads`` caps torch's CPU
    threads (several workers on one host should share the cores, not oversubscribe them)."""
    if threads:
        import torch

        torch.set_num_threads(threads)
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    from models.pipeline import Pipeline
    from models.tsdf import warm_up

    pipe = Pipeline.load(model, device=device, detail_backend=detail_backend)
    warm_up()  # compile (or load from numba's cache) the TSDF kernels now, not in the first invert job
    return pipe


def describe_error(exc: BaseException) -> tuple[str, str]:
    """``(error_type, message)`` for a job failure: the numerical core's typed errors keep their
    ``error_type``; anything else is an ``internal_error`` (a bug, logged with its traceback)."""
    error_type = getattr(type(exc), "error_type", None)
    if isinstance(error_type, str):
        return error_type, str(exc) or type(exc).__name__
    return "internal_error", f"{type(exc).__name__}: {exc}"


def sampler_of(request: JobRequest, info: dict[str, Any]) -> str:
    """The request's sampler, or the default when the request leaves it open: its noise mode's (invert,
    manipulation), else the model's."""
    if isinstance(request, NoiseChoice):
        return request.run_sampler()
    return getattr(request, "sampler", None) or info.get("default_sampler", "ddpm")


def steps_of(request: JobRequest, info: dict[str, Any]) -> int:
    """The request's steps, or the default of its sampler (the model's own for its default sampler)."""
    steps = getattr(request, "steps", None)
    if steps is not None:
        return int(steps)
    return int(info.get("sampler_steps", {}).get(sampler_of(request, info), info.get("default_steps", 100)))


def export_shape(mesh: trimesh.Trimesh, primary: str, code: ShapeCode | None, meta: dict[str, Any],
                 formats: tuple[str, ...] = EXPORT_FORMATS) -> StoredShape:
    """The stored formats, the requested one first (it is kept first under the size cap), and the shape
    code that makes the result a shape handle."""
    from models.mesh_io import export_mesh

    order = [primary, *[f for f in formats if f != primary]]
    files = {fmt: export_mesh(mesh, fmt) for fmt in order}
    meta = {**meta, "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces))}
    return StoredShape(files=files, latent=code.to_bytes() if code is not None else None, meta=meta)


# --- generate ----------------------------------------------------------------------------------------


def _generate_key(request: JobRequest, info: dict[str, Any]) -> Hashable:
    assert isinstance(request, GenerateRequest)
    return ("generate", info.get("name"), sampler_of(request, info), steps_of(request, info), request.eta)


def run_generate(pipe: Pipeline, jobs: list[JobInput], progress: ProgressFn,
                 options: RunOptions) -> list[JobOutput]:
    """All jobs' seeds in one sampling call per ``max_batch`` shapes; shape k depends only on its seed,
    so each job gets exactly what it would get alone."""
    requests = [j.request for j in jobs]
    assert all(isinstance(r, GenerateRequest) for r in requests)
    first: GenerateRequest = requests[0]  # type: ignore[assignment]
    steps = steps_of(first, pipe.info)
    seeds = [s for r in requests for s in r.seeds()]  # type: ignore[attr-defined]
    generated = []
    per_call = max(1, options.max_batch)
    for start in range(0, len(seeds), per_call):
        generated += pipe.generate(seeds[start:start + per_call], sampler=sampler_of(first, pipe.info), steps=steps,
                                   eta=first.eta, progress=progress)
    outputs, pos = [], 0
    for request in requests:
        mine = generated[pos:pos + request.shapes()]
        pos += request.shapes()
        t0 = time.perf_counter()
        shapes = [export_shape(g.mesh, request.format, g.code, {"seed": int(g.seed)}, options.formats)
                  for g in mine]
        timings = {**{k: float(v) for k, v in mine[0].timings.items()}, "export": time.perf_counter() - t0}
        outputs.append(JobOutput(shapes, timings))
    return outputs


# --- invert ------------------------------------------------------------------------------------------


def run_invert(pipe: Pipeline, jobs: list[JobInput], progress: ProgressFn,
               options: RunOptions) -> list[JobOutput]:
    """Encode an uploaded mesh to its latent (then optionally refine by diffusion) and decode it."""
    (job,) = jobs
    request = job.request
    assert isinstance(request, InvertRequest)
    if not job.payload:
        from models.errors import InvalidMesh

        raise InvalidMesh("the uploaded mesh is missing (it expired before the job ran)")
    steps = steps_of(request, pipe.info)
    res = pipe.invert(job.payload, file_type=job.params.get("file_type"), seed=request.seed,
                      sampler=sampler_of(request, pipe.info), steps=steps,
                      refine_steps=request.refine_steps, refine_target=request.refine_target, progress=progress,
                      noise=request.noise, noise_steps=noise_steps(steps))
    t0 = time.perf_counter()
    meta = {"seed": request.seed, "chamfer": float(res.chamfer), "noise": request.noise}
    shape = export_shape(res.mesh, request.format, res.code, meta, options.formats)
    timings = {**{k: float(v) for k, v in res.timings.items()}, "export": time.perf_counter() - t0}
    return [JobOutput([shape], timings)]


# --- manipulation (interpolate, part-replace, part-interpolate, part-regenerate) ---------------------


def run_manipulation(pipe: Pipeline, jobs: list[JobInput], progress: ProgressFn,
                     options: RunOptions) -> list[JobOutput]:
    """One job alone (its outputs are already sampled as one batch): sources -> latents -> shapes."""
    (job,) = jobs
    request = job.request
    assert isinstance(request, ManipulationRequest)
    made, timings = manipulate(pipe, request, job.latents, job.payload, progress, options.max_batch)
    t0 = time.perf_counter()
    shapes = [export_shape(m.mesh, request.format, m.code, m.meta, options.formats) for m in made]
    return [JobOutput(shapes, {**timings, "export": time.perf_counter() - t0})]


RUNNERS: dict[str, JobRunner] = {
    "generate": JobRunner(run_generate, batch_key=_generate_key),
    "invert": JobRunner(run_invert, uses_upload=True),
    # uses_upload: inline mesh sources live in the job's input blob
    **{name: JobRunner(run_manipulation, uses_upload=True) for name in sorted(MANIPULATION_JOB_TYPES)},
}
