"""Manipulation jobs on the worker: resolve each source to a shape code, then run ``models.manipulation``.

Knows nothing of Redis: the service hands in the handles' codes (read just before the job runs) and
the job's input blob (inline meshes). The numerical core is imported inside the functions, as in
:mod:`worker.runner`, so that the worker loop stays light to import and test.
"""

from __future__ import annotations

import base64
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypedDict, TypeVar

from wavediff.client.contract import (
    HandleSource,
    InterpolateRequest,
    ManipulationRequest,
    MeshSource,
    PartInterpolateRequest,
    PartRegenerateRequest,
    PartReplaceRequest,
    RegionRequest,
    SeedSource,
    StoredMeshSource,
    refine_steps_for,
)
from wavediff.client.errors import HandleExpired
from wavediff.client.formats import sniff_format
from wavediff.worker.sandbox import VolumeFn, in_process_volume
from wavediff.worker.uploads import upload_volume

if TYPE_CHECKING:  # pragma: no cover
    from wavediff.models.inference.codes import ShapeCode
    from wavediff.models.inference.pipeline import GeneratedShape, Pipeline

ProgressFn = Callable[[str, int, int], "bool | None"]
T = TypeVar("T")


class _Sampling(TypedDict):
    """Keyword arguments every ``models.inference.manipulation`` job function takes."""

    sampler: str
    steps: int
    progress: ProgressFn
    use_noise: bool


class _Mixing(_Sampling):
    """Those of the region-aware functions (part replace, interpolate, regenerate)."""

    margin: float
    mode: str
    delta_t: int
    harmonize: int


@dataclass
class Made:
    """One output shape: its mesh, the code stored as its handle, and the result's metadata."""

    mesh: Any
    code: ShapeCode | None
    meta: dict[str, Any]


class StageClock:
    """A progress callback that also times the stages it sees: the manipulation functions report their
    stages (sampling, detail, meshing) but return no timings."""

    def __init__(self, progress: ProgressFn) -> None:
        self.progress = progress
        self.timings: dict[str, float] = {}
        self._stage: str | None = None
        self._since = time.perf_counter()

    def __call__(self, stage: str, step: int, total: int) -> bool | None:
        self._enter(stage)
        return self.progress(stage, step, total)

    def as_stage(self, stage: str) -> ProgressFn:
        """Report another computation's steps under ``stage`` (a seed source's sampling is ``resolve``)."""
        return lambda _inner, step, total: self(stage, step, total)

    def stop(self) -> dict[str, float]:
        self._enter(None)
        return self.timings

    def _enter(self, stage: str | None) -> None:
        if stage == self._stage:
            return
        now = time.perf_counter()
        if self._stage is not None:
            self.timings[self._stage] = self.timings.get(self._stage, 0.0) + now - self._since
        self._stage, self._since = stage, now


def _check(progress: ProgressFn, stage: str, step: int, total: int) -> None:
    from wavediff.models.progress import check_progress  # the numerical core stays a lazy import here

    check_progress(progress, stage, step, total)


def _chunks(items: Sequence[T], size: int) -> list[Sequence[T]]:
    return [items[i:i + size] for i in range(0, len(items), max(1, size))]


# --- sources -----------------------------------------------------------------------------------------


def _mesh_bytes(name: str, source: StoredMeshSource | MeshSource, payload: bytes | None) -> tuple[bytes, str | None]:
    from wavediff.models.errors import InvalidMesh

    if isinstance(source, MeshSource):  # not through the API (a job written by hand, a test): decode here
        data = base64.b64decode(source.mesh)
        return data, sniff_format(data)
    ref = source.upload
    if payload is None or len(payload) < ref.offset + ref.size:
        raise InvalidMesh(f"the mesh of source {name!r} is missing (it expired before the job ran)")
    return payload[ref.offset:ref.offset + ref.size], ref.file_type


def _handle_code(pipe: Pipeline, name: str, handle: str, codes: dict[str, bytes | None]) -> ShapeCode:
    from wavediff.models.errors import InvalidRequest
    from wavediff.models.inference.codes import ShapeCode

    data = codes.get(handle)
    if data is None:
        raise HandleExpired(f"shape {handle} (source {name!r}) expired before this job ran; submit its job again")
    try:
        code = ShapeCode.from_bytes(data)
    except ValueError as exc:
        raise InvalidRequest(f"source {name!r}: shape {handle} holds no readable shape code ({exc})") from exc
    why = code.check(pipe.preset.generator.latent_dim, sum(pipe.offset_sizes), pipe.preset.coarse_size)
    if why is not None:
        raise InvalidRequest(f"source {name!r}: shape {handle} has {why}: it comes from another model")
    return code


def source_code(pipe: Pipeline, name: str, source: Any, request: ManipulationRequest, steps: int,
                codes: dict[str, bytes | None], payload: bytes | None, progress: ProgressFn,
                volume: VolumeFn = in_process_volume) -> ShapeCode:
    """The shape code of one source: a stored handle, a generated sample, or an inline mesh converted by
    ``volume`` (its ``up`` turned to +y) and encoded as invert encodes it
    (:func:`wavediff.models.inference.inversion.code_of_mesh`)."""
    from wavediff.models.inference import manipulation
    from wavediff.models.inference.inversion import code_of_mesh

    if isinstance(source, HandleSource):
        return _handle_code(pipe, name, source.handle, codes)
    if isinstance(source, SeedSource):
        return manipulation.code_of_seed(pipe, source.seed, request.run_sampler(), steps, progress=progress,
                                         use_noise=request.noise == "inverted")
    data, file_type = _mesh_bytes(name, source, payload)
    converted, _ = upload_volume(pipe, volume, data, file_type, source.up)
    code, _, _ = code_of_mesh(pipe, converted, refine_steps_for(request.noise, source.refine_steps),
                              source.refine_target, seed=request.seed or 0, progress=progress,
                              with_noise=request.noise == "inverted", sampling_steps=steps)
    return code


def resolve_sources(pipe: Pipeline, request: ManipulationRequest, steps: int, codes: dict[str, bytes | None],
                    payload: bytes | None, clock: StageClock, volume: VolumeFn = in_process_volume
                    ) -> dict[str, ShapeCode]:
    """``{"a": code_a, "b": code_b}``; the ``resolve`` stage (a repeated source is resolved once)."""
    sources = request.sources()
    out: dict[str, ShapeCode] = {}
    seen: dict[str, ShapeCode] = {}
    for i, (name, source) in enumerate(sources.items()):
        _check(clock, "resolve", i, len(sources))
        key = source.model_dump_json()
        if key not in seen:
            seen[key] = source_code(pipe, name, source, request, steps, codes, payload, clock.as_stage("resolve"),
                                    volume)
        out[name] = seen[key]
    _check(clock, "resolve", len(sources), len(sources))
    return out


# --- the four job types ------------------------------------------------------------------------------


def _region(pipe: Pipeline, request: RegionRequest, steps: int) -> list[Any]:
    from wavediff.models.errors import InvalidRequest
    from wavediff.models.representation.regions import parse_region

    if request.mode != "direct" and request.delta_t >= steps:
        raise InvalidRequest(f"delta_t ({request.delta_t}) must be smaller than steps ({steps}), or the region "
                             "is never combined")
    return parse_region([box.model_dump() for box in request.region])


def _generated(pipe: Pipeline, request: ManipulationRequest, z: dict[str, ShapeCode], steps: int,
               progress: ProgressFn, max_batch: int) -> list[tuple[GeneratedShape, dict[str, Any]]]:
    """Shapes with their result metadata, in chunks of at most ``max_batch`` processes (region-aware jobs
    run two per output); per-sample noise makes a chunked job the same as an unchunked one."""
    from wavediff.models.inference import manipulation

    seed = request.seed or 0
    common: _Sampling = {"sampler": request.run_sampler(), "steps": steps, "progress": progress,
                         "use_noise": request.noise == "inverted"}
    out: list[tuple[GeneratedShape, dict[str, Any]]] = []
    if isinstance(request, InterpolateRequest):
        for chunk in _chunks(request.alphas, max_batch):
            shapes = manipulation.interpolate(pipe, z["a"], z["b"], chunk, seed=seed, method=request.method, **common)
            out += [(s, {"seed": s.seed, "alpha": a}) for s, a in zip(shapes, chunk, strict=True)]
        return out
    assert isinstance(request, RegionRequest)
    boxes = _region(pipe, request, steps)
    mix: _Mixing = {"margin": request.margin, "mode": request.mode, "delta_t": request.delta_t,
                    "harmonize": request.harmonize, **common}
    per_call = max(1, max_batch // 2)
    if isinstance(request, PartReplaceRequest):
        shape = manipulation.part_replace(pipe, z["a"], z["b"], boxes, seed=seed, donor_seed=request.donor_seed,
                                          **mix)
        return [(shape, {"seed": shape.seed})]
    if isinstance(request, PartInterpolateRequest):
        for chunk in _chunks(request.alphas, per_call):
            shapes = manipulation.part_interpolate(pipe, z["a"], z["b"], boxes, chunk, seed=seed,
                                                   method=request.method, **mix)
            out += [(s, {"seed": s.seed, "alpha": a}) for s, a in zip(shapes, chunk, strict=True)]
        return out
    assert isinstance(request, PartRegenerateRequest)
    for chunk in _chunks(range(request.n), per_call):
        shapes = manipulation.part_regenerate(pipe, z["a"], boxes, n=len(chunk), seed=seed + chunk[0],
                                   source_seed=request.source_seed, **mix)
        out += [(s, {"seed": s.seed}) for s in shapes]
    return out


def _own_codes(pipe: Pipeline, shapes: list[GeneratedShape], with_noise: bool, steps: int,
               progress: ProgressFn) -> list[ShapeCode | None]:
    """z = Enc(C) of each output's own coarse volume, as generate stores: a result's handle then stands
    for the edited shape, not for the source it was conditioned on. ``with_noise`` adds each output's x_T
    by DDIM inversion under that code (an output mixes two processes, or was sampled under another code,
    so no start noise reproduces it under its own). That inversion is the plain one: the fixed-point
    iterations an invert job takes by default were measured on uploaded meshes, not on outputs."""
    import numpy as np
    import torch

    if "encoder" not in pipe.nets:
        return [None] * len(shapes)
    volumes = []
    for s in shapes:
        assert s.coarse is not None  # the manipulation functions return each shape with its coarse volume
        volumes.append(s.coarse)
    coarse = torch.as_tensor(np.stack(volumes))[:, None]
    codes: list[ShapeCode | None] = list(pipe.codes_of_coarse(coarse))
    return pipe.invert_noise(coarse, codes, progress, steps, fixed_point=0) if with_noise else codes


def manipulate(pipe: Pipeline, request: ManipulationRequest, steps: int, codes: dict[str, bytes | None],
               payload: bytes | None, progress: ProgressFn, max_batch: int = 8,
               volume: VolumeFn = in_process_volume) -> tuple[list[Made], dict[str, float]]:
    """Run one manipulation job sampling with ``steps`` (decided from the model's card): its output shapes
    and the seconds per stage. Inline meshes are converted by ``volume``."""
    clock = StageClock(progress)
    z = resolve_sources(pipe, request, steps, codes, payload, clock, volume)
    generated = _generated(pipe, request, z, steps, clock, max_batch)
    _check(clock, "encoding", 0, 1)
    own = _own_codes(pipe, [g for g, _ in generated], request.noise == "inverted", steps,
                     clock.as_stage("encoding"))
    timings = clock.stop()
    return [Made(g.mesh, zk, meta) for (g, meta), zk in zip(generated, own, strict=True)], timings
