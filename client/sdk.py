"""Python SDK for the wavediff API: :class:`Client` (sync) and :class:`AsyncClient` (asyncio), on httpx.

Submitting returns a :class:`Job` at once (the API answers 202); ``job.wait()`` polls until it
finishes (with a tqdm bar of steps), ``job.result(k)`` downloads shape ``k``. Every API error is
raised as the :mod:`client.errors` class of its ``error_type``.

Every submit method takes ``model=`` (a name from ``models()``); unset, the client's own ``model``, else the
deployment's default model.

Manipulation methods take *sources*: a shape handle (``"job_id.k"``, a :class:`Job` — its shape 0 —,
``job.handle(k)``, a ``ResultInfo``), a seed (``7`` or ``{"seed": 7}``), or a mesh (a path, bytes, or
:func:`mesh_source` for refinement steps), sent base64-encoded.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import time
import uuid
from collections.abc import AsyncIterator, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import httpx
from pydantic import ValidationError

from wavediff.client.contract import (
    HANDLE_PATTERN,
    JOB_TYPES,
    REFINE_TARGET,
    GenerateRequest,
    InvertRequest,
    JobCreated,
    JobInfo,
    JobRequest,
    JobStatus,
    ModelInfo,
    ModelList,
    ReconstructRequest,
    ResultInfo,
)
from wavediff.client.errors import (
    ConnectionFailed,
    InvalidRegion,
    ResultNotFound,
    ValidationFailed,
    WaitTimeout,
    WavediffAPIError,
    error_from_body,
)

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

DEFAULT_URL = "http://127.0.0.1:8000"
DEFAULT_TIMEOUT = httpx.Timeout(30.0, connect=5.0)  # per request; long jobs are polled, not awaited
# A stale keep-alive connection or a restarting API fails before any response; every request is safe to
# resend (GET/DELETE are idempotent and each POST carries an Idempotency-Key), so the SDK retries these.
RETRYABLE = (httpx.ConnectError, httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError)
RETRIES = 2
MeshSource = str | Path | bytes | bytearray
# What a manipulation source argument may be (see the module docstring); a region is boxes {min, max}.
SourceLike = Any
RegionLike = Sequence[Mapping[str, Sequence[float]]] | Mapping[str, Sequence[float]]
_HANDLE = re.compile(HANDLE_PATTERN)
R = TypeVar("R", bound=JobRequest)


def _options(request_type: type[JobRequest], /, **values: Any) -> Any:
    """Validate options before sending, raising the class of the API's own 422 (``validation_error``, or
    ``invalid_region`` when the region is what is wrong)."""
    try:
        return request_type(**values)
    except ValidationError as exc:
        region = any(e.get("type") == "invalid_region" for e in exc.errors())
        raise (InvalidRegion if region else ValidationFailed)(str(exc)) from exc


def mesh_source(mesh: MeshSource, refine_steps: int | None = None,
                refine_target: str = REFINE_TARGET, up: str = "+y") -> dict[str, Any]:
    """An inline mesh source (path or bytes of OBJ, OFF, PLY, STL, GLB, glTF), inverted by the worker;
    ``refine_steps`` unset: the job's noise decides (0 from own x_T, 400 from seed noise); ``up``: the
    file's up axis (``UP_HELP``: +y, -y, +x, -x, +z, -z)."""
    data = bytes(mesh) if isinstance(mesh, bytes | bytearray) else Path(mesh).read_bytes()
    source: dict[str, Any] = {"mesh": base64.b64encode(data).decode("ascii"), "refine_target": refine_target,
                              "up": up}
    if refine_steps is not None:
        source["refine_steps"] = refine_steps
    return source


def _result_handle(result: ResultInfo) -> str:
    if result.handle is None:
        raise ValidationFailed(f"result {result.index} has no shape code, so it is no shape handle")
    return result.handle


def source(value: SourceLike) -> dict[str, Any]:
    """The wire form of a source argument: ``{"handle"}``, ``{"seed"}`` or ``{"mesh", "refine_steps"}``."""
    if isinstance(value, Job | AsyncJob):
        return {"handle": value.handle(0)}
    if isinstance(value, ResultInfo):
        return {"handle": _result_handle(value)}
    if isinstance(value, JobInfo):
        if not value.results:
            raise ValidationFailed(f"job {value.id} has no results (it is {value.status.value})")
        return {"handle": _result_handle(value.results[0])}
    if isinstance(value, Mapping):
        return dict(value)
    if isinstance(value, int) and not isinstance(value, bool):
        return {"seed": value}
    if isinstance(value, str) and _HANDLE.fullmatch(value):
        return {"handle": value}  # pass a Path for a file whose name looks like a handle
    if isinstance(value, str | Path | bytes | bytearray):
        return mesh_source(value)
    raise ValidationFailed(f"cannot use {type(value).__name__} as a source: give a handle, a Job, a seed, "
                           "a mesh path or mesh bytes")


def _region(value: RegionLike) -> Any:
    return [dict(value)] if isinstance(value, Mapping) else [dict(b) if isinstance(b, Mapping) else b for b in value]


def _manipulation(job_type: str, **values: Any) -> Any:
    """Options of a manipulation job type from SDK arguments (sources and region normalised)."""
    for name in ("a", "b"):
        if name in values:
            values[name] = source(values[name])
    if "region" in values:
        values["region"] = _region(values["region"])
    if "alphas" in values:
        values["alphas"] = [float(a) for a in values["alphas"]]
    return _options(JOB_TYPES[job_type], **values)


def _raise_for(resp: httpx.Response) -> None:
    if resp.is_success:
        return
    try:
        body: Any = resp.json()
    except ValueError:
        body = resp.text
    raise error_from_body(body, resp.status_code, dict(resp.headers))


def _job_error(info: JobInfo) -> WavediffAPIError:
    """The exception a finished-but-unsuccessful job raises from ``wait``."""
    body = info.error.model_dump() if info.error else {"error": f"job {info.status.value}",
                                                        "error_type": info.status.value}
    exc = error_from_body(body)
    exc.job = info
    return exc


def _with_model(options: R, model: str | None) -> R:
    """The options with the client's default model where the call named none."""
    return options if options.model or not model else options.model_copy(update={"model": model})


def _idempotency(key: str | None) -> dict[str, str]:
    """Every submission carries a key (a fresh one unless given), so a resent POST is the same job."""
    return {"Idempotency-Key": key or uuid.uuid4().hex}


def _headers(api_key: str | None, extra: dict[str, str] | None = None) -> dict[str, str]:
    headers = {"Accept": "application/json", **(extra or {})}
    if api_key:
        headers["Authorization"] = f"Bearer {api_key}"
    return headers


def _upload_form(upload: MeshSource, options: JobRequest, filename: str | None) -> tuple[dict, dict]:
    """Multipart fields (the options) and the file of an upload job (invert, reconstruct)."""
    if isinstance(upload, bytes | bytearray):
        data, name = bytes(upload), filename or "upload"
    else:
        path = Path(upload)
        data, name = path.read_bytes(), filename or path.name
    fields = {k: str(v) for k, v in options.model_dump(exclude_none=True).items()}
    return fields, {"file": (name, data, "application/octet-stream")}


def _format_of(path: Path, fmt: str | None) -> str | None:
    return fmt or (path.suffix.lstrip(".").lower() or None)


class _SSE:
    """Incremental Server-Sent Events parser: feed lines, get ``(event, data)`` at each blank line."""

    def __init__(self) -> None:
        self.event = "message"
        self.data: list[str] = []

    def feed(self, line: str) -> tuple[str, str] | None:
        if not line:
            if not self.data:
                self.event = "message"
                return None
            out = (self.event, "\n".join(self.data))
            self.event, self.data = "message", []
            return out
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        value = value[1:] if value.startswith(" ") else value
        if name == "event":
            self.event = value
        elif name == "data":
            self.data.append(value)
        return None


def _event_info(event: str, data: str) -> JobInfo | None:
    if event == "error":
        raise error_from_body(json.loads(data))
    if event in ("progress", "done"):
        return JobInfo.model_validate_json(data)
    return None


class _ProgressBar:
    """A tqdm bar of the current stage's steps (created lazily, only if asked for). It turns itself off when
    stderr is not a terminal (``disable=None``): a piped or logged ``wait()`` writes no progress lines."""

    def __init__(self, enabled: bool, job_id: str) -> None:
        self.enabled, self.label = enabled, job_id[:8]
        self.bar: Any = None
        self.stage: str | None = None

    def update(self, info: JobInfo) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=None, unit="step", desc=f"{self.label} {info.status.value}", disable=None)
        p = info.progress
        if p is None:
            if info.queue_position is not None:
                self.bar.set_postfix(queue_position=info.queue_position, refresh=False)
            self.bar.set_description(f"{self.label} {info.status.value}")
            return
        if p.stage != self.stage:
            self.stage = p.stage
            self.bar.set_description(f"{self.label} {p.stage}", refresh=False)
            self.bar.set_postfix({}, refresh=False)
            self.bar.reset(total=max(p.total, 1))
        self.bar.n = min(p.step, self.bar.total)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --------------------------------------------------------------------------------------------------
# sync
# --------------------------------------------------------------------------------------------------


class Job:
    """Handle on a submitted job (cheap: holds the id and the client)."""

    def __init__(self, client: Client, job_id: str, fmt: str = "glb") -> None:
        self.client, self.id, self.format = client, job_id, fmt

    def __repr__(self) -> str:
        return f"Job({self.id!r})"

    @property
    def path(self) -> str:
        return f"/v1/jobs/{self.id}"

    def status(self) -> JobInfo:
        return JobInfo.model_validate(self.client._request("GET", self.path).json())

    def wait(self, timeout: float = 600.0, progress: bool = True, poll_interval: float = 0.5) -> JobInfo:
        """Poll until the job finishes; returns its info, or raises the job's error (e.g.
        ``InvalidMesh``, ``JobCanceled``) or ``WaitTimeout``."""
        deadline, bar = time.monotonic() + timeout, _ProgressBar(progress, self.id)
        try:
            while True:
                info = self.status()
                bar.update(info)
                if info.status.finished:
                    break
                if time.monotonic() > deadline:
                    raise WaitTimeout(f"job {self.id} still {info.status.value} after {timeout:g} s")
                time.sleep(poll_interval)
        finally:
            bar.close()
        if info.status is not JobStatus.succeeded:
            raise _job_error(info)
        return info

    def events(self) -> Iterator[JobInfo]:
        """The job's Server-Sent Events: its info on every change, ending with the final state."""
        parser = _SSE()
        timeout = httpx.Timeout(self.client.timeout.connect, read=None)
        with self.client.http.stream("GET", f"{self.path}/events", timeout=timeout,
                                     headers={"Accept": "text/event-stream"}) as resp:
            if not resp.is_success:
                resp.read()
                _raise_for(resp)
            for line in resp.iter_lines():
                msg = parser.feed(line)
                if msg and (info := _event_info(*msg)) is not None:
                    yield info
                    if info.status.finished:
                        return

    def cancel(self) -> JobInfo:
        return JobInfo.model_validate(self.client._request("DELETE", self.path).json())

    def result(self, k: int = 0, format: str | None = None) -> bytes:
        """Bytes of shape ``k`` in ``format`` (default: the format asked for at submission). A format the
        workers did not store (they keep GLB and the job's own) is converted here from the GLB, where
        trimesh is installed."""
        try:
            return self._result(k, format)
        except ResultNotFound:
            if not _convertible(format):
                raise
            return _converted(self._result(k, "glb"), str(format))

    def _result(self, k: int, format: str | None) -> bytes:
        params = {"format": format} if format else None
        return self.client._request("GET", f"{self.path}/results/{k}", params=params).content

    def latent(self, k: int = 0) -> bytes:
        """The shape code of shape ``k`` as .npz bytes: ``numpy.load(io.BytesIO(b))["z"]`` is the latent,
        ``["offset"]`` (refined inversions only) the offsets to the generator's per-block projections."""
        return self.client._request("GET", f"{self.path}/results/{k}/latent").content

    def handle(self, k: int = 0) -> str:
        """Shape handle of result ``k`` (``"{job_id}.{k}"``), a source for the manipulation methods."""
        return f"{self.id}.{k}"

    def save(self, path: str | Path, k: int = 0, format: str | None = None) -> Path:
        """Write shape ``k``; the format defaults to the file's suffix."""
        path = Path(path)
        path.write_bytes(self.result(k, _format_of(path, format)))
        return path

    def mesh(self, k: int = 0) -> trimesh.Trimesh:
        """Shape ``k`` as a ``trimesh.Trimesh`` (needs trimesh installed)."""
        return _load_mesh(self.result(k, "glb"))


class Client:
    """Synchronous client. ``Client("http://host:8000", api_key=..., model=...)``; use as a context manager.
    ``model`` is the model of every job whose call names none (unset: the deployment's default). Every job
    method takes ``join_gaps`` (unset: the model's; 0: the paper's zero level set; ``JOIN_GAPS_HELP``)."""

    def __init__(self, base_url: str = DEFAULT_URL, api_key: str | None = None,
                 timeout: float | httpx.Timeout = DEFAULT_TIMEOUT,
                 transport: httpx.BaseTransport | None = None, model: str | None = None) -> None:
        self.model = model
        self.timeout = timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout, connect=5.0)
        self.http = httpx.Client(base_url=base_url, headers=_headers(api_key), timeout=self.timeout,
                                 transport=transport)

    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        for attempt in range(RETRIES + 1):
            try:
                resp = self.http.request(method, path, **kwargs)
                break
            except RETRYABLE as exc:
                if attempt == RETRIES:
                    raise ConnectionFailed(f"cannot reach {self.http.base_url}: {exc!r}") from exc
                time.sleep(0.2 * (attempt + 1))
            except httpx.TransportError as exc:
                raise ConnectionFailed(f"cannot reach {self.http.base_url}: {exc!r}") from exc
        _raise_for(resp)
        return resp

    def submit(self, job_type: str, options: JobRequest, idempotency_key: str | None = None) -> Job:
        """Queue a JSON job of any type (``generate``; manipulation types as they are added)."""
        options = _with_model(options, self.model)
        headers = _idempotency(idempotency_key)
        body = options.model_dump(mode="json", exclude_none=True)
        resp = self._request("POST", f"/v1/{job_type}", json=body, headers=headers)
        return Job(self, JobCreated.model_validate(resp.json()).job_id, options.format)

    def generate(self, n: int = 1, seed: int | None = None, sampler: str | None = None, steps: int | None = None,
                 eta: float = 0.0, format: str = "glb", idempotency_key: str | None = None,
                 model: str | None = None,
                 join_gaps: float | None = None) -> Job:
        """Queue ``n`` unconditional shapes (seeds ``seed .. seed+n-1``; random if ``seed`` is None)."""
        options = _options(GenerateRequest, n=n, seed=seed, sampler=sampler, steps=steps, eta=eta,
                           format=format, model=model, join_gaps=join_gaps)
        return self.submit("generate", options, idempotency_key)

    def invert(self, mesh: MeshSource, seed: int = 0, sampler: str | None = None,
               noise: str = "inverted", steps: int | None = None,
               refine_steps: int | None = None, refine_target: str = REFINE_TARGET, format: str = "glb",
               filename: str | None = None, idempotency_key: str | None = None, model: str | None = None,
               join_gaps: float | None = None, inversion_iters: int | None = None,
               mesh_upsample: int | None = None, up: str = "+y", frame: str = "input") -> Job:
        """Upload a mesh (path or bytes: OBJ, OFF, PLY, STL, GLB, glTF) and queue its inversion.
        ``mesh_upsample``: the surface from the field's cubic spline at that many times the grid (unset: the
        model's; 1: the grid's own marching cubes). ``up``: the file's up axis (+y, -y, +x, -x, +z, -z; e.g.
        ``"+z"`` for CAD, 3-D printing and Blender files). ``frame``: ``"input"`` returns the result where the
        upload was, ``"model"`` in the model's normalised frame; ``ResultInfo.model_from_input`` maps between."""
        options = _options(InvertRequest, seed=seed, sampler=sampler,
                           noise=noise, steps=steps, refine_steps=refine_steps,
                           refine_target=refine_target, format=format, model=model, join_gaps=join_gaps,
                           inversion_iters=inversion_iters, mesh_upsample=mesh_upsample, up=up, frame=frame)
        return self._submit_upload("invert", mesh, options, filename, idempotency_key)

    def reconstruct(self, source: MeshSource, seed: int = 0, sampler: str | None = None, noise: str = "none",
                    steps: int | None = None, format: str = "glb", filename: str | None = None,
                    idempotency_key: str | None = None, model: str | None = None,
                    join_gaps: float | None = None, up: str = "+y", frame: str = "input") -> Job:
        """Upload a point cloud (PLY with vertices only, .xyz, .pts, .npy (N, 3)) or one image (PNG, JPEG) of
        a shape, as a path or bytes, and queue its reconstruction: a mesh and a shape handle, as invert gives.
        ``up`` and ``frame`` as in :meth:`invert`, for point clouds (an image has no up axis: +y only)."""
        options = _options(ReconstructRequest, seed=seed, sampler=sampler, noise=noise, steps=steps,
                           format=format, model=model, join_gaps=join_gaps, up=up, frame=frame)
        return self._submit_upload("reconstruct", source, options, filename, idempotency_key)

    def _submit_upload(self, job_type: str, upload: MeshSource, options: JobRequest, filename: str | None,
                       idempotency_key: str | None) -> Job:
        data, files = _upload_form(upload, _with_model(options, self.model), filename)
        resp = self._request("POST", f"/v1/{job_type}", data=data, files=files,
                             headers=_idempotency(idempotency_key))
        return Job(self, JobCreated.model_validate(resp.json()).job_id, options.format)

    # -- manipulation: sources are handles, Jobs, seeds or meshes (see the module docstring) -------------
    def interpolate(self, a: SourceLike, b: SourceLike, alphas: Sequence[float], *, method: str = "linear",
                    seed: int | None = None, sampler: str | None = None,
                    noise: str = "inverted", steps: int | None = None, format: str = "glb",
                    idempotency_key: str | None = None, model: str | None = None,
                    join_gaps: float | None = None) -> Job:
        """One shape per α in [0, 1] along the path from ``a`` to ``b`` (see ``InterpolateRequest``)."""
        options = _manipulation("interpolate", a=a, b=b, alphas=alphas, method=method, seed=seed,
                                sampler=sampler, noise=noise, steps=steps, format=format, model=model,
                                join_gaps=join_gaps)
        return self.submit("interpolate", options, idempotency_key)

    def part_replace(self, a: SourceLike, b: SourceLike, region: RegionLike, *, margin: float = 0.0,
                     mode: str = "full", delta_t: int = 10, harmonize: int = 10, seed: int | None = None,
                     donor_seed: int | None = None, sampler: str | None = None,
                     noise: str = "inverted", steps: int | None = None,
                     format: str = "glb", idempotency_key: str | None = None, model: str | None = None,
                     join_gaps: float | None = None) -> Job:
        """``a`` with the region (boxes ``{"min": [x, y, z], "max": [x, y, z]}`` in [-1, 1]³) from ``b``."""
        options = _manipulation("part-replace", a=a, b=b, region=region, margin=margin, mode=mode, delta_t=delta_t,
                                harmonize=harmonize, seed=seed, donor_seed=donor_seed, sampler=sampler, noise=noise,
                                steps=steps, format=format, model=model, join_gaps=join_gaps)
        return self.submit("part-replace", options, idempotency_key)

    def part_interpolate(self, a: SourceLike, b: SourceLike, region: RegionLike, alphas: Sequence[float], *,
                         method: str = "linear", margin: float = 0.0, mode: str = "full", delta_t: int = 10,
                         harmonize: int = 10, seed: int | None = None, sampler: str | None = None,
                         noise: str = "inverted", steps: int | None = None, format: str = "glb",
                         idempotency_key: str | None = None, model: str | None = None,
                         join_gaps: float | None = None) -> Job:
        """One shape per α: only the region of ``a`` moves toward ``b``."""
        options = _manipulation("part-interpolate", a=a, b=b, region=region, alphas=alphas, method=method,
                                margin=margin, mode=mode, delta_t=delta_t, harmonize=harmonize, seed=seed,
                                sampler=sampler, noise=noise, steps=steps, format=format, model=model,
                                join_gaps=join_gaps)
        return self.submit("part-interpolate", options, idempotency_key)

    def part_regenerate(self, a: SourceLike, region: RegionLike, n: int = 1, *, seed: int | None = None,
                        source_seed: int = 0, margin: float = 0.0, mode: str = "full", delta_t: int = 10,
                        harmonize: int = 10, sampler: str | None = None,
                        noise: str = "inverted", steps: int | None = None, format: str = "glb",
                        idempotency_key: str | None = None, model: str | None = None,
                        join_gaps: float | None = None) -> Job:
        """``n`` variants of ``a`` with the region re-generated (seeds ``seed .. seed+n-1``)."""
        options = _manipulation("part-regenerate", a=a, region=region, n=n, seed=seed, source_seed=source_seed,
                                margin=margin, mode=mode, delta_t=delta_t, harmonize=harmonize, sampler=sampler,
                                noise=noise,
                                steps=steps, format=format, model=model, join_gaps=join_gaps)
        return self.submit("part-regenerate", options, idempotency_key)

    def job(self, job_id: str) -> Job:
        return Job(self, job_id)

    def models(self) -> list[ModelInfo]:
        return ModelList.model_validate(self._request("GET", "/v1/models").json()).models

    def health(self) -> bool:
        return self._request("GET", "/healthz").json().get("status") == "ok"

    def ready(self, model: str | None = None) -> dict[str, Any]:
        """The /readyz body (``models``: name -> ``{ready, workers}``); raises ``NotReady`` /
        ``RedisUnavailable`` while no model (or not ``model``) has a ready worker."""
        return self._request("GET", "/readyz", params={"model": model} if model else None).json()

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------------
# async
# --------------------------------------------------------------------------------------------------


class AsyncJob:
    """The asyncio twin of :class:`Job` (no progress bar: pass a callback to ``wait`` instead)."""

    def __init__(self, client: AsyncClient, job_id: str, fmt: str = "glb") -> None:
        self.client, self.id, self.format = client, job_id, fmt

    def __repr__(self) -> str:
        return f"AsyncJob({self.id!r})"

    @property
    def path(self) -> str:
        return f"/v1/jobs/{self.id}"

    async def status(self) -> JobInfo:
        return JobInfo.model_validate((await self.client._request("GET", self.path)).json())

    async def wait(self, timeout: float = 600.0, poll_interval: float = 0.5, progress: Any = None) -> JobInfo:
        """Poll until finished; ``progress`` may be a callable receiving each JobInfo."""
        deadline = time.monotonic() + timeout
        while True:
            info = await self.status()
            if callable(progress):
                progress(info)
            if info.status.finished:
                break
            if time.monotonic() > deadline:
                raise WaitTimeout(f"job {self.id} still {info.status.value} after {timeout:g} s")
            await asyncio.sleep(poll_interval)
        if info.status is not JobStatus.succeeded:
            raise _job_error(info)
        return info

    async def events(self) -> AsyncIterator[JobInfo]:
        parser = _SSE()
        timeout = httpx.Timeout(self.client.timeout.connect, read=None)
        async with self.client.http.stream("GET", f"{self.path}/events", timeout=timeout,
                                           headers={"Accept": "text/event-stream"}) as resp:
            if not resp.is_success:
                await resp.aread()
                _raise_for(resp)
            async for line in resp.aiter_lines():
                msg = parser.feed(line)
                if msg and (info := _event_info(*msg)) is not None:
                    yield info
                    if info.status.finished:
                        return

    async def cancel(self) -> JobInfo:
        return JobInfo.model_validate((await self.client._request("DELETE", self.path)).json())

    async def result(self, k: int = 0, format: str | None = None) -> bytes:
        try:
            return await self._result(k, format)
        except ResultNotFound:
            if not _convertible(format):
                raise
            return _converted(await self._result(k, "glb"), str(format))

    async def _result(self, k: int, format: str | None) -> bytes:
        params = {"format": format} if format else None
        return (await self.client._request("GET", f"{self.path}/results/{k}", params=params)).content

    async def latent(self, k: int = 0) -> bytes:
        return (await self.client._request("GET", f"{self.path}/results/{k}/latent")).content

    def handle(self, k: int = 0) -> str:
        return f"{self.id}.{k}"

    async def save(self, path: str | Path, k: int = 0, format: str | None = None) -> Path:
        path = Path(path)
        path.write_bytes(await self.result(k, _format_of(path, format)))
        return path

    async def mesh(self, k: int = 0) -> trimesh.Trimesh:
        return _load_mesh(await self.result(k, "glb"))


class AsyncClient:
    """Asynchronous client; ``async with AsyncClient(url, model=...) as c: job = await c.generate()``."""

    def __init__(self, base_url: str = DEFAULT_URL, api_key: str | None = None,
                 timeout: float | httpx.Timeout = DEFAULT_TIMEOUT,
                 transport: httpx.AsyncBaseTransport | None = None, model: str | None = None) -> None:
        self.model = model
        self.timeout = timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout, connect=5.0)
        self.http = httpx.AsyncClient(base_url=base_url, headers=_headers(api_key), timeout=self.timeout,
                                      transport=transport)

    async def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        for attempt in range(RETRIES + 1):
            try:
                resp = await self.http.request(method, path, **kwargs)
                break
            except RETRYABLE as exc:
                if attempt == RETRIES:
                    raise ConnectionFailed(f"cannot reach {self.http.base_url}: {exc!r}") from exc
                await asyncio.sleep(0.2 * (attempt + 1))
            except httpx.TransportError as exc:
                raise ConnectionFailed(f"cannot reach {self.http.base_url}: {exc!r}") from exc
        _raise_for(resp)
        return resp

    async def submit(self, job_type: str, options: JobRequest,
                     idempotency_key: str | None = None) -> AsyncJob:
        options = _with_model(options, self.model)
        headers = _idempotency(idempotency_key)
        resp = await self._request("POST", f"/v1/{job_type}",
                                   json=options.model_dump(mode="json", exclude_none=True), headers=headers)
        return AsyncJob(self, JobCreated.model_validate(resp.json()).job_id, options.format)

    async def generate(self, n: int = 1, seed: int | None = None, sampler: str | None = None,
                       steps: int | None = None, eta: float = 0.0, format: str = "glb",
                       idempotency_key: str | None = None, model: str | None = None,
                       join_gaps: float | None = None) -> AsyncJob:
        options = _options(GenerateRequest, n=n, seed=seed, sampler=sampler, steps=steps, eta=eta,
                           format=format, model=model, join_gaps=join_gaps)
        return await self.submit("generate", options, idempotency_key)

    async def invert(self, mesh: MeshSource, seed: int = 0, sampler: str | None = None,
                     noise: str = "inverted", steps: int | None = None,
                     refine_steps: int | None = None, refine_target: str = REFINE_TARGET,
                     format: str = "glb", filename: str | None = None,
                     idempotency_key: str | None = None, model: str | None = None,
                     join_gaps: float | None = None, inversion_iters: int | None = None,
                     mesh_upsample: int | None = None, up: str = "+y", frame: str = "input") -> AsyncJob:
        """As :meth:`Client.invert`."""
        options = _options(InvertRequest, seed=seed, sampler=sampler,
                           noise=noise, steps=steps, refine_steps=refine_steps,
                           refine_target=refine_target, format=format, model=model, join_gaps=join_gaps,
                           inversion_iters=inversion_iters, mesh_upsample=mesh_upsample, up=up, frame=frame)
        return await self._submit_upload("invert", mesh, options, filename, idempotency_key)

    async def reconstruct(self, source: MeshSource, seed: int = 0, sampler: str | None = None,
                          noise: str = "none", steps: int | None = None, format: str = "glb",
                          filename: str | None = None, idempotency_key: str | None = None,
                          model: str | None = None,
                          join_gaps: float | None = None, up: str = "+y", frame: str = "input") -> AsyncJob:
        """As :meth:`Client.reconstruct`."""
        options = _options(ReconstructRequest, seed=seed, sampler=sampler, noise=noise, steps=steps,
                           format=format, model=model, join_gaps=join_gaps, up=up, frame=frame)
        return await self._submit_upload("reconstruct", source, options, filename, idempotency_key)

    async def _submit_upload(self, job_type: str, upload: MeshSource, options: JobRequest, filename: str | None,
                             idempotency_key: str | None) -> AsyncJob:
        data, files = _upload_form(upload, _with_model(options, self.model), filename)
        resp = await self._request("POST", f"/v1/{job_type}", data=data, files=files,
                                   headers=_idempotency(idempotency_key))
        return AsyncJob(self, JobCreated.model_validate(resp.json()).job_id, options.format)

    # -- manipulation: sources are handles, Jobs, seeds or meshes (see the module docstring) -------------
    async def interpolate(self, a: SourceLike, b: SourceLike, alphas: Sequence[float], *, method: str = "linear",
                          seed: int | None = None, sampler: str | None = None,
                          noise: str = "inverted", steps: int | None = None, format: str = "glb",
                          idempotency_key: str | None = None, model: str | None = None,
                          join_gaps: float | None = None) -> AsyncJob:
        """One shape per α in [0, 1] along the path from ``a`` to ``b`` (see ``InterpolateRequest``)."""
        options = _manipulation("interpolate", a=a, b=b, alphas=alphas, method=method, seed=seed,
                                sampler=sampler, noise=noise, steps=steps, format=format, model=model,
                                join_gaps=join_gaps)
        return await self.submit("interpolate", options, idempotency_key)

    async def part_replace(self, a: SourceLike, b: SourceLike, region: RegionLike, *, margin: float = 0.0,
                           mode: str = "full", delta_t: int = 10, harmonize: int = 10, seed: int | None = None,
                           donor_seed: int | None = None, sampler: str | None = None,
                           noise: str = "inverted", steps: int | None = None,
                           format: str = "glb", idempotency_key: str | None = None,
                           model: str | None = None,
                           join_gaps: float | None = None) -> AsyncJob:
        """``a`` with the region (boxes ``{"min": [x, y, z], "max": [x, y, z]}`` in [-1, 1]³) from ``b``."""
        options = _manipulation("part-replace", a=a, b=b, region=region, margin=margin, mode=mode, delta_t=delta_t,
                                harmonize=harmonize, seed=seed, donor_seed=donor_seed, sampler=sampler, noise=noise,
                                steps=steps, format=format, model=model, join_gaps=join_gaps)
        return await self.submit("part-replace", options, idempotency_key)

    async def part_interpolate(self, a: SourceLike, b: SourceLike, region: RegionLike, alphas: Sequence[float], *,
                               method: str = "linear", margin: float = 0.0, mode: str = "full", delta_t: int = 10,
                               harmonize: int = 10, seed: int | None = None, sampler: str | None = None,
                               noise: str = "inverted", steps: int | None = None, format: str = "glb",
                               idempotency_key: str | None = None, model: str | None = None,
                               join_gaps: float | None = None) -> AsyncJob:
        """One shape per α: only the region of ``a`` moves toward ``b``."""
        options = _manipulation("part-interpolate", a=a, b=b, region=region, alphas=alphas, method=method,
                                margin=margin, mode=mode, delta_t=delta_t, harmonize=harmonize, seed=seed,
                                sampler=sampler, noise=noise, steps=steps, format=format, model=model,
                                join_gaps=join_gaps)
        return await self.submit("part-interpolate", options, idempotency_key)

    async def part_regenerate(self, a: SourceLike, region: RegionLike, n: int = 1, *, seed: int | None = None,
                              source_seed: int = 0, margin: float = 0.0, mode: str = "full", delta_t: int = 10,
                              harmonize: int = 10, sampler: str | None = None,
                              noise: str = "inverted", steps: int | None = None, format: str = "glb",
                              idempotency_key: str | None = None, model: str | None = None,
                              join_gaps: float | None = None) -> AsyncJob:
        """``n`` variants of ``a`` with the region re-generated (seeds ``seed .. seed+n-1``)."""
        options = _manipulation("part-regenerate", a=a, region=region, n=n, seed=seed, source_seed=source_seed,
                                margin=margin, mode=mode, delta_t=delta_t, harmonize=harmonize, sampler=sampler,
                                noise=noise,
                                steps=steps, format=format, model=model, join_gaps=join_gaps)
        return await self.submit("part-regenerate", options, idempotency_key)

    def job(self, job_id: str) -> AsyncJob:
        return AsyncJob(self, job_id)

    async def models(self) -> list[ModelInfo]:
        return ModelList.model_validate((await self._request("GET", "/v1/models")).json()).models

    async def health(self) -> bool:
        return (await self._request("GET", "/healthz")).json().get("status") == "ok"

    async def ready(self, model: str | None = None) -> dict[str, Any]:
        return (await self._request("GET", "/readyz", params={"model": model} if model else None)).json()

    async def aclose(self) -> None:
        await self.http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()


def _convertible(fmt: str | None) -> bool:
    """Whether a format the server did not store can be made here from its GLB (needs trimesh)."""
    if not fmt or fmt.lower() == "glb":
        return False
    try:
        import trimesh  # noqa: F401
    except ImportError:
        return False
    return True


def _converted(glb: bytes, fmt: str) -> bytes:
    out = _load_mesh(glb).export(file_type=fmt.lower())
    return out.encode() if isinstance(out, str) else bytes(out)


def _load_mesh(glb: bytes) -> trimesh.Trimesh:
    try:
        import io

        import trimesh
    except ImportError as exc:  # pragma: no cover - trimesh is optional for the SDK
        raise ImportError("Job.mesh() needs trimesh: pip install trimesh (or use result()/save())") from exc
    mesh = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh")
    if not isinstance(mesh, trimesh.Trimesh):  # force="mesh" makes one; trimesh types load() as any Geometry
        raise TypeError(f"trimesh loaded the result as a {type(mesh).__name__}, not a mesh")
    return mesh
