"""The wire contract: request, job and error models shared by the API, the workers and the SDK.

Bounds live here, in one place, so that the API rejects a bad request with a 422 before it is queued
and the SDK can validate the same request before sending it.
"""

from __future__ import annotations

import secrets
from enum import Enum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

API_VERSION = "v1"
SAMPLERS = ("ddpm", "ddim", "dpmsolver")
MAX_SHAPES = 16  # shapes per generate job; bigger requests are split by the worker into batches
MAX_STEPS = 1000
SEED_MAX = 2**31 - 1  # seeds are non-negative int32, valid for every backend's generator

Sampler = Literal["ddpm", "ddim", "dpmsolver"]
OutputFormat = Literal["glb", "obj", "ply", "stl", "off"]


class JobStatus(str, Enum):
    """Lifecycle: queued -> running -> succeeded | failed | canceled (queued -> canceled too)."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    canceled = "canceled"

    @property
    def finished(self) -> bool:
        return self in (JobStatus.succeeded, JobStatus.failed, JobStatus.canceled)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class JobRequest(_Strict):
    """Base of every job type's options; ``finalize`` runs once in the API before the job is stored."""

    format: OutputFormat = Field("glb", description="Preferred download format (all are stored).")

    def finalize(self) -> JobRequest:
        """Resolve server-chosen values (e.g. a random seed) so the stored job is reproducible."""
        return self

    def shapes(self) -> int:
        """How many shapes the job yields: its size when packed into a batch."""
        return 1


class GenerateRequest(JobRequest):
    """Unconditional generation of ``n`` shapes; shape ``k`` uses seed ``seed + k``."""

    n: int = Field(1, ge=1, le=MAX_SHAPES, description="Number of shapes.")
    seed: int | None = Field(None, ge=0, le=SEED_MAX, description="Seed of the first shape; random if unset.")
    sampler: Sampler = "ddpm"
    steps: int | None = Field(None, ge=1, le=MAX_STEPS, description="Denoising steps (model default).")
    eta: float = Field(0.0, ge=0.0, le=1.0, description="DDIM stochasticity.")

    def finalize(self) -> GenerateRequest:
        if self.seed is not None:
            return self
        return self.model_copy(update={"seed": secrets.randbelow(SEED_MAX - MAX_SHAPES)})

    def shapes(self) -> int:
        return self.n

    def seeds(self) -> list[int]:
        """Per-shape seeds (wrapping inside the int32 range)."""
        base = self.seed or 0
        return [(base + k) % (SEED_MAX + 1) for k in range(self.n)]


class InvertRequest(JobRequest):
    """Options of ``POST /v1/invert`` (multipart form fields beside the uploaded mesh)."""

    seed: int = Field(0, ge=0, le=SEED_MAX)
    sampler: Sampler = "ddpm"
    steps: int | None = Field(None, ge=1, le=MAX_STEPS)
    refine_steps: int = Field(0, ge=0, le=MAX_STEPS, description="Diffusion refinement steps after encoding.")


# Job types: name -> options model. A new job type is one entry here plus one runner in
# worker/runner.py; the API routes every type not in UPLOAD_JOB_TYPES as JSON `POST /v1/{name}`.
JOB_TYPES: dict[str, type[JobRequest]] = {"generate": GenerateRequest, "invert": InvertRequest}
UPLOAD_JOB_TYPES = frozenset({"invert"})


class ErrorBody(BaseModel):
    """Every error, on the wire and on a failed job."""

    error: str
    error_type: str


class Progress(BaseModel):
    stage: str
    step: int
    total: int


class JobCreated(BaseModel):
    job_id: str
    status: JobStatus = JobStatus.queued
    status_url: str


class ResultInfo(BaseModel):
    """One output shape: download links per stored format plus what the worker measured."""

    index: int
    url: str
    formats: dict[str, str] = Field(default_factory=dict, description="format -> download URL")
    latent_url: str | None = None
    seed: int | None = None
    vertices: int | None = None
    faces: int | None = None
    chamfer: float | None = None


class JobInfo(BaseModel):
    """``GET /v1/jobs/{id}``."""

    id: str
    type: str
    status: JobStatus
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    queue_position: int | None = Field(None, description="Jobs ahead of this one while queued (0 = next).")
    progress: Progress | None = None
    timings: dict[str, float] = Field(default_factory=dict, description="Seconds per stage.")
    error: ErrorBody | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    attempts: int = 0
    batch_size: int | None = Field(None, description="Shapes sampled together with this job's.")
    worker: str | None = None
    cancel_requested: bool = False
    results: list[ResultInfo] = Field(default_factory=list)
    result_url: str | None = None
    events_url: str
    results_expire_at: float | None = None


class ModelInfo(BaseModel):
    """A model served by at least one live worker (``GET /v1/models``)."""

    name: str
    preset: str | None = None
    category: str | None = None
    resolution: int | None = None
    has_encoder: bool | None = None
    samplers: list[str] = Field(default_factory=list)
    default_steps: int | None = None
    workers: int = 0
    devices: list[str] = Field(default_factory=list)


class ModelList(BaseModel):
    models: list[ModelInfo]
