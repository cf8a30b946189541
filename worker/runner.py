"""Job runners: the registry of job types a worker executes, and the only module that touches the
numerical core (``models`` is imported inside the functions, so the worker loop stays light to test).

Adding a job type = its options model in ``client.contract.JOB_TYPES`` + one :class:`JobRunner` in
:data:`RUNNERS` (a ``run`` function, and a ``batch_key`` if jobs of that type can share a batch). The
manipulation types' numerical glue lives in :mod:`worker.manipulate`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from wavediff.client.contract import (
    MANIPULATION_JOB_TYPES,
    UP_OF_AN_IMAGE,
    GenerateRequest,
    InvertRequest,
    JobRequest,
    ManipulationRequest,
    ModelCard,
    ReconstructRequest,
)
from wavediff.worker.manipulate import ProgressFn, manipulate
from wavediff.worker.queue import StoredShape
from wavediff.worker.sandbox import VolumeFn, in_process_volume
from wavediff.worker.uploads import upload_volume

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

    from wavediff.models.inference.codes import ShapeCode
    from wavediff.models.inference.pipeline import Pipeline

@dataclass
class JobInput:
    """One started job handed to a runner."""

    job_id: str
    request: JobRequest
    params: dict[str, Any]
    payload: bytes | None = None
    latents: dict[str, bytes | None] = field(default_factory=dict)  # handle -> .npy bytes (None: expired)
    deadline: float | None = None  # time.monotonic() by which the job must end (the worker's job timeout)

    def time_left(self) -> float | None:
        return None if self.deadline is None else max(0.01, self.deadline - time.monotonic())


@dataclass
class JobOutput:
    shapes: list[StoredShape]
    timings: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RunOptions:
    """Worker-wide knobs a runner needs: shapes per sampling call, the formats to store, and how an upload
    becomes a TSDF (in this process, or in the worker's :class:`~wavediff.worker.sandbox.MeshSandbox`)."""

    max_batch: int = 8
    formats: tuple[str, ...] = ("glb",)  # besides each job's own (WorkerSettings.formats)
    mesh_volume: VolumeFn = in_process_volume


RunFn = Callable[["Pipeline", list[JobInput], ProgressFn, RunOptions], list[JobOutput]]


def _not_batchable(request: JobRequest, card: ModelCard) -> Hashable | None:
    return None


@dataclass(frozen=True)
class JobRunner:
    """``run(pipe, jobs, progress, options)`` returns one output per job, in order. ``batch_key``
    returns equal keys for jobs that may be sampled together, ``None`` for a job that runs alone."""

    run: RunFn
    batch_key: Callable[[JobRequest, ModelCard], Hashable | None] = _not_batchable
    uses_upload: bool = False  # the job's input bytes are fetched from Redis for it


def model_folder(model: str | Path | None) -> Path:
    """The folder ``--model`` names: a bundled model's name (a folder beside ``BUNDLED``), else a path;
    ``None`` is the bundled default. The model's name is the folder's name. Raises ``ModelNotFound``
    (listing the bundled names) for a bare name that is neither."""
    from wavediff.models.errors import ModelNotFound
    from wavediff.models.nn.checkpoint import BUNDLED

    if model is None:
        return BUNDLED
    text = str(model)
    bundled = BUNDLED.parent / text
    if Path(text).name == text != ".." and (bundled / "config.json").is_file():  # a bare name, not a path
        return bundled
    path = Path(text).expanduser().resolve()
    if not path.is_dir():
        names = sorted(p.name for p in BUNDLED.parent.iterdir() if (p / "config.json").is_file())
        raise ModelNotFound(f"no model {text!r}: not a bundled model ({', '.join(names)}) nor a folder")
    return path


def load_pipeline(model: str | Path | None, device: str = "cpu", detail_backend: str = "torch",
                  threads: int | None = None, precision: str = "auto", warm_tsdf: bool = True) -> Pipeline:
    """Load once per worker process (``model`` as :func:`model_folder` reads it). ``threads`` caps torch's
    CPU threads (several workers on one host should share the cores, not oversubscribe them). ``warm_tsdf``
    compiles the TSDF kernels here; a worker whose uploads are converted in its sandbox does not need them."""
    from wavediff.models.representation import tsdf

    if threads:
        import torch

        torch.set_num_threads(threads)
        tsdf.set_threads(threads)
    from wavediff.models.inference.pipeline import Pipeline

    pipe = Pipeline.load(model_folder(model), device=device, detail_backend=detail_backend, precision=precision)
    if warm_tsdf:
        tsdf.warm_up()  # compile (or load from numba's cache) the TSDF kernels now, not in the first invert job
    return pipe


def describe_error(exc: BaseException) -> tuple[str, str]:
    """``(error_type, message)`` for a job failure, written for the job's user: the typed errors keep their
    ``error_type`` and message; anything else is an ``internal_error`` whose exception class and text go
    to the worker's log (a bug, logged with its traceback by the caller), not to the user."""
    error_type = getattr(type(exc), "error_type", None)
    if isinstance(error_type, str):
        return error_type, str(exc) or type(exc).__name__
    if isinstance(exc, MemoryError):
        return "internal_error", "the worker ran out of memory running this job; try fewer shapes at once"
    return "internal_error", "the worker hit an internal error running this job; it is in the worker's log"


def export_shape(mesh: trimesh.Trimesh, primary: str, code: ShapeCode | None, meta: dict[str, Any],
                 formats: tuple[str, ...] = ("glb",)) -> StoredShape:
    """The stored formats, the requested one first (it is kept first under the size cap), and the shape
    code that makes the result a shape handle."""
    from wavediff.models.representation.mesh_io import export_mesh

    order = [primary, *[f for f in formats if f != primary]]
    files = {fmt: export_mesh(mesh, fmt) for fmt in order}
    meta = {**meta, "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces))}
    if "iso_level" in mesh.metadata:  # above 0 where join_gaps joined a shape that fell into pieces
        meta["iso_level"] = mesh.metadata["iso_level"]
    return StoredShape(files=files, latent=code.to_bytes() if code is not None else None, meta=meta)


# --- generate ----------------------------------------------------------------------------------------


def _generate_key(request: JobRequest, card: ModelCard) -> Hashable:
    assert isinstance(request, GenerateRequest)
    return ("generate", card.name, *card.sampling(request), request.eta, card.joining(request))


def run_generate(pipe: Pipeline, jobs: list[JobInput], progress: ProgressFn,
                 options: RunOptions) -> list[JobOutput]:
    """All jobs' seeds in one sampling call per ``max_batch`` shapes; shape k depends only on its seed,
    so each job gets exactly what it would get alone."""
    requests = [j.request for j in jobs if isinstance(j.request, GenerateRequest)]
    assert len(requests) == len(jobs), "a generate batch holds only generate jobs"
    first = requests[0]
    sampler, steps = pipe.card.sampling(first)  # the batch key makes it the same for every job here
    seeds = [s for r in requests for s in r.seeds()]
    generated = []
    per_call = max(1, options.max_batch)
    for start in range(0, len(seeds), per_call):
        generated += pipe.generate(seeds[start:start + per_call], sampler=sampler, steps=steps, eta=first.eta,
                                   progress=progress)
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
        from wavediff.models.errors import InvalidMesh

        raise InvalidMesh("the uploaded mesh is missing (it expired before the job ran)")
    from wavediff.models.inference.inversion import invert
    from wavediff.models.progress import check_progress

    sampler, steps = pipe.card.sampling(request)
    check_progress(progress, "encoding", 0, 1)
    t0 = time.perf_counter()
    volume, chosen = upload_volume(pipe, options.mesh_volume, job.payload, job.params.get("file_type"), request.up,
                                   timeout_s=job.time_left())
    upload_s = time.perf_counter() - t0
    res = invert(pipe, volume, seed=request.seed, sampler=sampler,
                 steps=steps, refine_steps=request.run_refine_steps(), refine_target=request.refine_target,
                 progress=progress, noise=request.noise, fixed_point=request.inversion_iters,
                 join_if_closer=request.join_gaps is None,  # a job's own join_gaps is applied as asked
                 mesh_upsample=request.mesh_upsample)
    meta = {"seed": request.seed, "chamfer": float(res.chamfer), "noise": request.noise, "input_faces": volume.faces,
            **chosen}
    mesh, placement = placed(res.mesh, request.frame, volume.model_from_input)
    return _one_shape(mesh, res.code, request, {**meta, **placement}, options, {"upload": upload_s, **res.timings})


# --- reconstruct -------------------------------------------------------------------------------------


def run_reconstruct(pipe: Pipeline, jobs: list[JobInput], progress: ProgressFn,
                    options: RunOptions) -> list[JobOutput]:
    """A point cloud or one image → its input kind's encoder → the shape's code → a mesh (as invert)."""
    (job,) = jobs
    request = job.request
    assert isinstance(request, ReconstructRequest)
    from wavediff.models.errors import InvalidInput

    if not job.payload:
        raise InvalidInput("the upload is missing (it expired before the job ran)")
    from wavediff.models.inference.reconstruct import reconstruct
    from wavediff.models.progress import check_progress
    from wavediff.models.representation.inputs import load_image, load_points

    kind, file_type = str(job.params.get("input_kind")), str(job.params.get("file_type"))
    if kind != "points" and request.up != "+y":
        raise InvalidInput(UP_OF_AN_IMAGE)
    check_progress(progress, "encoding", 0, 1)
    t0 = time.perf_counter()
    model_from_input = None
    if kind == "points":
        from wavediff.models.representation.frame import cloud_to_model

        data, model_from_input = cloud_to_model(load_points(job.payload, file_type), request.up)
    else:
        data = load_image(job.payload)
    upload_s = time.perf_counter() - t0
    sampler, steps = pipe.card.sampling(request)
    res = reconstruct(pipe, kind, data, seed=request.seed, sampler=sampler, steps=steps, noise=request.noise,
                      progress=progress)
    meta = {"seed": request.seed, "noise": request.noise, "input_kind": kind, "input_format": file_type}
    mesh, placement = placed(res.mesh, request.frame, model_from_input)  # an image: always the model frame
    return _one_shape(mesh, res.code, request, {**meta, **placement}, options, {"upload": upload_s, **res.timings})


def placed(mesh: trimesh.Trimesh, frame: str, model_from_input: Any) -> tuple[trimesh.Trimesh, dict[str, Any]]:
    """The result in the ``frame`` asked for, and what its record says of it: the frame it is in and the
    upload's 4×4 to the model frame. Only the exported mesh moves: the chamfer was measured, and the shape
    code taken, in the model frame (manipulation reuses the code, and regions are given in that frame)."""
    if model_from_input is None:  # an image: it has no coordinates to return to
        return mesh, {"frame": "model"}
    from wavediff.models.representation.frame import as_rows, to_input_frame

    placement = {"frame": frame, "model_from_input": as_rows(model_from_input)}
    return (to_input_frame(mesh, model_from_input) if frame == "input" else mesh), placement


def _one_shape(mesh: trimesh.Trimesh, code: ShapeCode, request: JobRequest, meta: dict[str, Any],
               options: RunOptions, timings: dict[str, float]) -> list[JobOutput]:
    """The output of a one-shape job (invert, reconstruct): the shape exported, and its timings."""
    t0 = time.perf_counter()
    shape = export_shape(mesh, request.format, code, meta, options.formats)
    return [JobOutput([shape], {**{k: float(v) for k, v in timings.items()}, "export": time.perf_counter() - t0})]


# --- manipulation (interpolate, part-replace, part-interpolate, part-regenerate) ---------------------


def run_manipulation(pipe: Pipeline, jobs: list[JobInput], progress: ProgressFn,
                     options: RunOptions) -> list[JobOutput]:
    """One job alone (its outputs are already sampled as one batch): sources -> latents -> shapes."""
    (job,) = jobs
    request = job.request
    assert isinstance(request, ManipulationRequest)
    _, steps = pipe.card.sampling(request)
    volume = functools.partial(options.mesh_volume, timeout_s=job.time_left(), interior=pipe.preset.upload_interior)
    made, timings = manipulate(pipe, request, steps, job.latents, job.payload, progress, options.max_batch, volume)
    t0 = time.perf_counter()
    shapes = [export_shape(m.mesh, request.format, m.code, m.meta, options.formats) for m in made]
    return [JobOutput(shapes, {**timings, "export": time.perf_counter() - t0})]


RUNNERS: dict[str, JobRunner] = {
    "generate": JobRunner(run_generate, batch_key=_generate_key),
    "invert": JobRunner(run_invert, uses_upload=True),
    "reconstruct": JobRunner(run_reconstruct, uses_upload=True),
    # uses_upload: inline mesh sources live in the job's input blob
    **{name: JobRunner(run_manipulation, uses_upload=True) for name in sorted(MANIPULATION_JOB_TYPES)},
}
