"""The wire contract: request, job and error models shared by the API, the workers and the SDK.

Bounds live here, in one place, so that the API rejects a bad request with a 422 before it is queued
and the SDK can validate the same request before sending it.
"""

from __future__ import annotations

import math
import re
import secrets
from enum import Enum
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic.json_schema import SkipJsonSchema
from pydantic_core import PydanticCustomError
from typing_extensions import Self

API_VERSION = "v1"
SAMPLERS = ("ddpm", "ddim", "dpmsolver")
MAX_SHAPES = 16  # shapes per generate job; bigger requests are split by the worker into batches
MAX_STEPS = 1000
# Shape-guided refinement of an inverted latent, the paper's default (Adam, lr 5e-2, 400 iterations).
REFINE_STEPS = 400  # the paper's shape-guided refinement; the default only when sampling from seed noise
# What the refinement moves: offsets to the generator's per-block projections of z (the default: it inverts
# better, see benchmarks/bench_manipulation.py), or z itself as in the paper.
RefineTarget = Literal["projections", "latent"]
REFINE_TARGET: RefineTarget = "projections"
MAX_INVERSION_ITERS = 8  # fixed-point iterations per DDIM inversion step
# The default inversion of an uploaded shape: 20 DDIM steps, each with up to 2 fixed-point iterations
# (Anderson-accelerated, depth 3) that stop once ε̂ changes by less than 0.1%, the two lowest-noise steps
# with up to 8 times as many, and an invert job samples back in the same 20. On 20 real chairs this came
# back closer to their visible surfaces (CD×10³ mean 0.660, worst 1.697, 16384 points) than 30 steps of up
# to 4 iterations at 0.3% (0.751 / 1.985) in 62–89 network calls instead of 68–104 (docs/inversion_real.md).
INVERSION_ITERS = 2
INVERSION_TOLERANCE = 1e-3
INVERSION_DEPTH = 3  # Anderson depth of those iterations (models.diffusion.samplers.anderson_mix)
INVERSION_LOW_NOISE_FACTOR = 8  # the two lowest-noise steps iterate up to this many times as long
ITERATED_INVERSION_STEPS = 20
SEED_MAX = 2**31 - 1  # seeds are non-negative int32, valid for every backend's generator
MAX_ALPHAS = 16  # interpolation weights (= output shapes) per manipulation job
MAX_VARIANTS = 8  # part-regenerate outputs
MAX_BOXES = 8  # boxes per region
MAX_JOIN_GAPS = 0.1  # the TSDF's clip: no level beyond it exists
MAX_MESH_UPSAMPLE = 4  # = wavediff.models.representation.MAX_UPSAMPLE (tests/test_meshing.py)
JOIN_GAPS_HELP = ("Where a shape's surface falls into pieces (thin legs or slats parted), mesh it at the lowest "
                  "iso level up to this offset (TSDF units, steps of 0.01; a 64³ voxel is 0.032) at which it is "
                  "one piece; whole shapes keep their zero level set. 0: the plain zero level set (the paper). "
                  "Unset: the model's default (GET /v1/models).")

# A model's name is its folder's name; it is part of Redis keys ({ns}:jobs:{model}), hence no ':' or spaces.
MODEL_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
_MODEL_NAME = re.compile(MODEL_NAME_PATTERN)

Sampler = Literal["ddpm", "ddim", "dpmsolver"]
OutputFormat = Literal["glb", "obj", "ply", "stl", "off"]

# The axis an upload calls up; the worker turns it to the model's +y by a proper rotation before it
# normalises (wavediff.models.representation.frame has the rotations and the front each one implies).
UpAxis = Literal["+y", "-y", "+x", "-x", "+z", "-z"]
UP_HELP = ("The upload's up axis: +y (glTF's convention, and most game and web assets), or -y, +x, -x, +z (CAD, "
           "3-D printing, Blender, ModelNet), -z. It is turned to the model's +y by a rotation (no mirror) before "
           "the shape is normalised; +z keeps the upload's -y as the front, as Blender's glTF export does.")
# A mesh upload may also leave the choice to the model (orientation.py): each of the six ups is scored by the
# model's own training loss, and the lowest wins; measured 73% right on real chairs, so +y stays the default.
MeshUp = Literal["+y", "-y", "+x", "-x", "+z", "-z", "auto"]
MESH_UP_HELP = (UP_HELP + " auto: the model picks the up it explains best (its training loss with each of the six; "
                "right for 88 of 120 real chairs turned six ways, 2026-12-24, and about 5 s more per upload); the "
                "result records the up it chose.")
UP_OF_AN_IMAGE = ("up applies to point clouds and meshes: an image has no up axis (the image encoder reads a view "
                  "of the shape in the model's own pose, y up); leave up unset, or +y")
# Where a result's mesh is: the model's normalised frame, or back where the upload was.
ResultFrame = Literal["input", "model"]
FRAME_HELP = ("input (the default): the result is mapped back onto the upload (the inverse of the up rotation and "
              "of the normalisation), so it overlays the uploaded file in any viewer, at its units; model: the "
              "model's frame (centred, longest side 1.8, y up), as generated and manipulated shapes are. Either "
              "way the result's model_from_input records the 4x4 between the two, and its chamfer and shape handle "
              "stay in the model frame.")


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


def _is_number_type(annotation: Any) -> bool:
    """Whether a field's type is (or holds) int or float: ``int | None``, ``list[float]``, ``Annotated[...]``."""
    if annotation in (int, float):
        return True
    return any(_is_number_type(arg) for arg in get_args(annotation) if isinstance(arg, type) or get_args(arg))


def _number_problem(value: Any, form: bool) -> str | None:
    """Why ``value`` is no JSON number (``true`` is not 1, ``"5"`` is not 5); form fields are strings."""
    if isinstance(value, bool):
        return "a number, not a boolean"
    if isinstance(value, str) and not form:
        return "a number, not a string"
    if isinstance(value, list | tuple):
        return next((p for v in value if (p := _number_problem(v, form))), None)
    return None


class _Strict(BaseModel):
    """Unknown fields are refused, and so are numbers that are not JSON numbers: pydantic's lax mode would
    take ``true`` as 1 and ``"5"`` as 5, which the schema (``type: integer``) does not allow. Multipart
    form fields are strings by nature: validate them with ``context={"form": True}``."""

    model_config = ConfigDict(extra="forbid")

    @field_validator("*", mode="before")
    @classmethod
    def _json_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name or "")
        if field is not None and _is_number_type(field.annotation):
            problem = _number_problem(value, bool((info.context or {}).get("form")))
            if problem:
                raise PydanticCustomError("number_type", "Input should be {problem}", {"problem": problem})
        return value



def is_model_name(name: str) -> bool:
    """Whether ``name`` can name a model: 1-64 letters, digits, ``.``, ``_`` or ``-``, not starting with a
    punctuation mark."""
    return bool(_MODEL_NAME.fullmatch(name))


class JobRequest(_Strict):
    """Base of every job type's options; ``finalize`` runs once in the API before the job is stored."""

    format: OutputFormat = Field(default="glb", description="Preferred download format (all are stored).")
    model: str | None = Field(default=None, pattern=MODEL_NAME_PATTERN, description=(
        "The model that runs the job (a name from GET /v1/models); unset: the deployment's default model."))
    join_gaps: float | None = Field(default=None, ge=0.0, le=MAX_JOIN_GAPS, description=JOIN_GAPS_HELP)

    def finalize(self) -> JobRequest:
        """Resolve server-chosen values (e.g. a random seed) so the stored job is reproducible."""
        return self

    def shapes(self) -> int:
        """How many shapes the job yields: its size when packed into a batch."""
        return 1

    def handles(self) -> list[str]:
        """Shape handles the job reads: the worker fetches their latents before it runs the job."""
        return []


class RandomSeed(_Strict):
    """A request whose unset ``seed`` the API draws once, so the stored job is reproducible."""

    seed: int | None = None

    def finalize(self) -> Self:
        if self.seed is not None:
            return self
        return self.model_copy(update={"seed": secrets.randbelow(SEED_MAX - MAX_SHAPES)})


class GenerateRequest(RandomSeed, JobRequest):
    """Unconditional generation of ``n`` shapes; shape ``k`` uses seed ``seed + k``."""

    n: int = Field(1, ge=1, le=MAX_SHAPES, description="Number of shapes.")
    seed: int | None = Field(None, ge=0, le=SEED_MAX, description="Seed of the first shape; random if unset.")
    sampler: Sampler | None = Field(None, description="ddpm, ddim or dpmsolver; unset: the model's default.")
    steps: int | None = Field(None, ge=1, le=MAX_STEPS, description="Denoising steps (model default).")
    eta: float = Field(0.0, ge=0.0, le=1.0, description="DDIM stochasticity.")

    def shapes(self) -> int:
        return self.n

    def seeds(self) -> list[int]:
        """Per-shape seeds (wrapping inside the int32 range)."""
        base = self.seed or 0
        return [(base + k) % (SEED_MAX + 1) for k in range(self.n)]


NoiseMode = Literal["inverted", "seed"]
NOISE_HELP = ("inverted: a source starts from its own x_T (DDIM inversion of its coarse volume) and is sampled by "
              "deterministic DDIM, so it comes back as it was and interpolation moves from a to b; seed: the "
              "paper's setting, every process starts from the seed's noise and only the code carries the shape.")


class NoiseChoice(_Strict):
    """Where sampling starts (``noise``), and the sampler that follows from it unless one is named."""

    # The rule of _deterministic below, in the schema: unless noise is 'seed', the sampler is ddim or unset.
    model_config = ConfigDict(json_schema_extra={"anyOf": [
        {"properties": {"noise": {"const": "seed"}}, "required": ["noise"]},
        {"properties": {"sampler": {"enum": ["ddim", None]}}},
    ]})

    noise: NoiseMode = Field("inverted", description=NOISE_HELP)

    @model_validator(mode="after")
    def _deterministic(self) -> NoiseChoice:
        sampler = getattr(self, "sampler", None)
        if self.noise != "seed" and sampler not in (None, "ddim"):
            raise ValueError(f"noise={self.noise!r} needs the deterministic sampler 'ddim', not {sampler!r}; "
                             "leave sampler unset, or send noise='seed'")
        return self

    def run_sampler(self) -> str:
        """The sampler this job runs: the named one, else ddim (a shape's own x_T) or ddpm (the paper's)."""
        return getattr(self, "sampler", None) or ("ddpm" if self.noise == "seed" else "ddim")


def refine_steps_for(noise: str, requested: int | None) -> int:
    """Refinement steps of an inversion: the requested ones, else 0 from the shape's own x_T (noise='inverted':
    the encoder's code alone came back closer, CD×10³ 2.50 against 6.93 after 400 steps, and 160 s sooner) and
    the paper's 400 from seed noise, where the code alone carries the shape."""
    if requested is not None:
        return requested
    return 0 if noise == "inverted" else REFINE_STEPS


class Placement(_Strict):
    """How an upload's coordinates are read (``up``) and where its result is returned (``frame``)."""

    up: UpAxis = Field("+y", description=UP_HELP)
    frame: ResultFrame = Field("input", description=FRAME_HELP)


class InvertRequest(Placement, NoiseChoice, JobRequest):
    """Options of ``POST /v1/invert`` (multipart form fields beside the uploaded mesh)."""

    up: MeshUp = Field("+y", description=MESH_UP_HELP)  # type: ignore[assignment]  # a mesh also takes auto

    seed: int = Field(0, ge=0, le=SEED_MAX)
    sampler: Sampler | None = Field(None, description="Unset: ddim with noise='inverted', ddpm with 'seed'.")
    steps: int | None = Field(None, ge=1, le=MAX_STEPS, description=(
        f"Sampling steps. Unset: {ITERATED_INVERSION_STEPS} with noise='inverted' (the inversion's own steps, "
        "so that sampling back retraces it), 50 with inversion_iters=0, the sampler's default with noise='seed'."))
    refine_steps: int | None = Field(None, ge=0, le=MAX_STEPS, description=(
        "Shape-guided latent refinement steps after encoding (0: encoder only). Unset: 0 with noise='inverted', "
        "400 (the paper's) with noise='seed'."))
    refine_target: RefineTarget = Field(REFINE_TARGET, description=(
        "What refinement moves: 'projections' (offsets to the generator's per-block projections of z) or "
        "'latent' (z itself, as in the paper)."))
    join_gaps: float | None = Field(default=None, ge=0.0, le=MAX_JOIN_GAPS, description=(
        JOIN_GAPS_HELP + " Unset, the joined surface is kept only where it is closer to the uploaded mesh than "
        "the zero level set."))
    inversion_iters: int | None = Field(None, ge=0, le=MAX_INVERSION_ITERS, description=(
        "Most fixed-point iterations per step of the DDIM inversion that finds the shape's x_T: they make the "
        "round trip retrace the shape more exactly; each costs one network call, and a step's iterations stop "
        f"once they change ε̂ by less than {INVERSION_TOLERANCE:.1%} (plain inversion: 1 call per step); the two "
        f"lowest-noise steps may take {INVERSION_LOW_NOISE_FACTOR} times as many. "
        f"0: plain DDIM inversion. Unset: the service's default, {INVERSION_ITERS}."))
    mesh_upsample: int | None = Field(None, ge=1, le=MAX_MESH_UPSAMPLE, description=(
        "Take the surface from the decoded field's cubic spline at this many times the model's grid, simplified "
        "back to the grid's own triangle count (0.3–0.9 s at 3× on a 64³ model): closer to the upload than "
        "the grid's own marching cubes. 1: the grid's own (as the paper and generate jobs). Unset: the "
        "model's invert_mesh_upsample (GET /v1/models)."))

    def run_refine_steps(self) -> int:
        return refine_steps_for(self.noise, self.refine_steps)


ReconstructNoise = Literal["none", "inverted", "seed"]


class ReconstructRequest(Placement, NoiseChoice, JobRequest):
    """Options of ``POST /v1/reconstruct`` (multipart form fields beside the uploaded point cloud or image).
    ``up`` and ``frame`` apply to point clouds; an image has neither an up axis nor coordinates, so ``up``
    other than +y is refused with it and its result is in the model frame (``frame: "model"`` on the result)."""

    noise: ReconstructNoise = Field("none", description=(  # type: ignore[assignment]
        "none (the default, the most faithful measured): the encoder's coarse volume goes straight to the "
        "detail predictor, no sampling; inverted: sampled back by DDIM from its own x_T, as invert does; "
        "seed: the paper's route, only the code z = Enc(C) carries the shape from the seed's noise. Every "
        "result's handle holds z and x_T, so it interpolates and part-edits like an inverted shape's."))
    seed: int = Field(0, ge=0, le=SEED_MAX)
    sampler: Sampler | None = Field(None, description="Unset: ddim with noise 'none' or 'inverted', ddpm with 'seed'.")
    steps: int | None = Field(None, ge=1, le=MAX_STEPS, description=(
        "Sampling steps, and at most 50 of them for x_T's DDIM inversion (unset: the sampler's default)."))


# --- manipulation: sources, regions, and the four job types -------------------------------------------

# A shape handle is "{job_id}.{k}": result k of a succeeded job, reusable while that result lives.
HANDLE_PATTERN = r"^[A-Za-z0-9_-]{8,64}\.(0|[1-9][0-9]{0,2})$"
_HANDLE = re.compile(HANDLE_PATTERN)


def parse_handle(handle: str) -> tuple[str, int]:
    """``"{job_id}.{k}"`` -> ``(job_id, k)``; ValueError when it is not a handle."""
    if not _HANDLE.fullmatch(handle):
        raise ValueError(f"not a shape handle ('<job_id>.<k>'): {handle!r}")
    job_id, _, k = handle.rpartition(".")
    return job_id, int(k)


class HandleSource(_Strict):
    """A stored result's shape code: generate, invert and manipulation results are handles."""

    handle: str = Field(pattern=HANDLE_PATTERN, description="'<job_id>.<k>' (ResultInfo.handle)")


class SeedSource(_Strict):
    """A generated sample: seed ``seed`` sampled unconditionally (the job's sampler and steps), then encoded."""

    seed: int = Field(ge=0, le=SEED_MAX)


# Base64 of at least one byte, padded, whitespace (line wrapping) allowed anywhere: exactly what the API decodes.
_B64 = r"(?:[A-Za-z0-9+/]\s*)"
BASE64_PATTERN = rf"^\s*(?:{_B64}{{4}})*(?:{_B64}{{4}}|{_B64}{{2}}=\s*=|{_B64}{{3}}=)\s*$"


class MeshSource(_Strict):
    """A mesh file sent inline, encoded by the worker as an invert job would (then optionally refined)."""

    mesh: str = Field(min_length=4, pattern=BASE64_PATTERN, description=(
        "Base64 of an OBJ, OFF, PLY, STL, GLB or glTF file, at most the server's upload limit once decoded."))
    refine_steps: int | None = Field(None, ge=0, le=MAX_STEPS, description=(
        "Shape-guided latent refinement steps (0: encoder only). Unset: as in InvertRequest, by the job's noise."))
    refine_target: RefineTarget = Field(REFINE_TARGET, description="As in InvertRequest.")
    up: MeshUp = Field("+y", description=MESH_UP_HELP)


class UploadRef(_Strict):
    """Where a mesh source's bytes lie in the job's input blob."""

    offset: int = Field(ge=0)
    size: int = Field(ge=1)
    file_type: str


class StoredMeshSource(_Strict):
    """A mesh source as it is stored: the API moved its bytes into the job's input blob, so that job hashes
    (and every status poll) stay small. Set by the API only; a client sending it gets a 422."""

    upload: UploadRef
    refine_steps: int | None = Field(None, ge=0, le=MAX_STEPS)
    refine_target: RefineTarget = REFINE_TARGET
    up: MeshUp = "+y"


_SOURCE_KINDS = {HandleSource: "handle", SeedSource: "seed", MeshSource: "mesh", StoredMeshSource: "upload"}


def _source_kind(value: Any) -> str | None:
    if isinstance(value, BaseModel):
        return _SOURCE_KINDS.get(type(value))
    if isinstance(value, dict):
        return next((kind for kind in _SOURCE_KINDS.values() if kind in value), None)
    return None


Source = Annotated[
    Annotated[HandleSource, Tag("handle")] | Annotated[SeedSource, Tag("seed")]
    | Annotated[MeshSource, Tag("mesh")]
    # Written by the API only (a client sending one gets a 422), so not part of the published schema.
    | Annotated[StoredMeshSource, Tag("upload"), SkipJsonSchema()],
    Discriminator(_source_kind, custom_error_type="invalid_source",
                  custom_error_message='a source is {"handle": "<job_id>.<k>"}, {"seed": <int>} or '
                                       '{"mesh": "<base64>", "refine_steps": <int>}'),
]


Coordinate = Annotated[float, Field(ge=-1.0, le=1.0)]


class RegionBox(_Strict):
    """An axis-aligned box in the normalised frame [-1, 1]³, ``min < max`` on every axis."""

    min: tuple[Coordinate, Coordinate, Coordinate]
    max: tuple[Coordinate, Coordinate, Coordinate]


def _region_error(message: str, **ctx: Any) -> PydanticCustomError:
    return PydanticCustomError("invalid_region", message, ctx or None)


def _corner(value: Any, where: str) -> tuple[float, float, float]:
    ok = isinstance(value, list | tuple) and len(value) == 3 and all(
        isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c) for c in value)
    if not ok:
        raise _region_error("{where} must be 3 finite numbers [x, y, z], got {value}", where=where,
                            value=repr(value)[:80])
    return float(value[0]), float(value[1]), float(value[2])


def check_region(value: Any) -> list[dict[str, tuple[float, float, float]]]:
    """The API's twin of ``models.regions.parse_region`` (pure Python: the API never imports ``models``).
    Every problem is an ``invalid_region`` error, so the API answers 422 ``invalid_region``."""
    if not isinstance(value, list | tuple) or not value or len(value) > MAX_BOXES:
        raise _region_error("a region is a list of 1 to {most} boxes {'min': [x, y, z], 'max': [x, y, z]}",
                            most=MAX_BOXES)
    boxes = []
    for i, box in enumerate(value):
        raw = box.model_dump() if isinstance(box, RegionBox) else box
        if not isinstance(raw, dict) or set(raw) != {"min", "max"}:
            raise _region_error("box {i} must be an object with exactly 'min' and 'max'", i=i)
        lo, hi = _corner(raw["min"], f"box {i} min"), _corner(raw["max"], f"box {i} max")
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise _region_error("box {i} is empty: min must be < max on every axis", i=i)
        if min(lo) < -1 or max(hi) > 1:
            raise _region_error("box {i} lies outside the normalised frame [-1, 1]^3", i=i)
        boxes.append({"min": lo, "max": hi})
    return boxes


Region = Annotated[list[RegionBox], BeforeValidator(check_region),
                   Field(min_length=1, max_length=MAX_BOXES, description="Union of boxes in [-1, 1]³.")]
Alphas = Annotated[list[Annotated[float, Field(ge=0.0, le=1.0)]],
                   Field(min_length=1, max_length=MAX_ALPHAS, description="One output shape per weight in [0, 1].")]
MixSampler = Literal["ddpm", "ddim"]  # the harmonisation re-noises: ancestral samplers only
Method = Literal["linear", "slerp"]


class ManipulationRequest(RandomSeed, NoiseChoice, JobRequest):
    """Options every manipulation job has. Sources are the fields ``a`` and ``b``."""

    seed: int | None = Field(None, ge=0, le=SEED_MAX, description="Noise seed; random (and recorded) if unset.")
    sampler: MixSampler | None = Field(None, description=(
        "ddpm or ddim (the mixing re-noises, which DPM-Solver's history cannot follow); unset: ddim with "
        "noise='inverted', ddpm with 'seed'."))
    steps: int | None = Field(None, ge=1, le=MAX_STEPS, description="Denoising steps (model default).")

    def sources(self) -> dict[str, Any]:
        """``{"a": source, "b": source}`` (those the type has)."""
        return {name: getattr(self, name) for name in ("a", "b") if name in type(self).model_fields}

    def handles(self) -> list[str]:
        return [s.handle for s in self.sources().values() if isinstance(s, HandleSource)]


class RegionRequest(ManipulationRequest):
    """Region-aware options: the coarse coefficients inside ``region`` come from a second process."""

    region: Region
    margin: float = Field(0.0, ge=0.0, le=0.5, description="Soft mask ramp outside the boxes (frame units).")
    mode: Literal["full", "no_harmonize", "direct"] = Field(
        "full", description="full: combine every delta_t steps and harmonise; no_harmonize: combine only; "
                            "direct: sample apart, swap once at the end.")
    delta_t: int = Field(10, ge=1, le=100, description=(
        "Sampler steps between two combinations; smaller than steps (unless mode is direct)."))
    harmonize: int = Field(10, ge=0, le=50, description="RePaint re-noise/denoise rounds per combination.")

    @model_validator(mode="after")
    def _combines(self) -> RegionRequest:
        if self.mode != "direct" and self.steps is not None and self.delta_t >= self.steps:
            raise ValueError(f"delta_t ({self.delta_t}) must be smaller than steps ({self.steps}), "
                             "or the region is never combined")
        return self


class _LatentPath(_Strict):
    """Fields of the α-sweeps from ``a`` toward ``b`` (whole-shape and part-wise interpolation)."""

    a: Source
    b: Source
    alphas: Alphas
    method: Method = "linear"

    def shapes(self) -> int:
        return len(self.alphas)


class InterpolateRequest(_LatentPath, ManipulationRequest):
    """Shapes along the path from ``a`` to ``b``, one per α: the codes interpolated, and x_T slerped
    (noise='inverted') or the same seed's noise for every α (noise='seed')."""


class PartReplaceRequest(RegionRequest):
    """``a`` with the region taken from the donor ``b``."""

    a: Source
    b: Source = Field(description="The donor.")
    donor_seed: int | None = Field(None, ge=0, le=SEED_MAX, description="Donor process seed (default: seed).")


class PartInterpolateRequest(_LatentPath, RegionRequest):
    """Only the region of ``a`` moves toward ``b``: one shape per α."""


class PartRegenerateRequest(RegionRequest):
    """``n`` variants of ``a`` whose region is re-generated unconditionally with seeds ``seed .. seed+n-1``."""

    a: Source
    n: int = Field(1, ge=1, le=MAX_VARIANTS)
    source_seed: int = Field(0, ge=0, le=SEED_MAX, description="Seed of the process that keeps a.")

    def shapes(self) -> int:
        return self.n


# Job types: name -> options model. A new job type is one entry here plus one runner in
# worker/runner.py; the API routes every type not in UPLOAD_JOB_TYPES as JSON `POST /v1/{name}`.
JOB_TYPES: dict[str, type[JobRequest]] = {
    "generate": GenerateRequest,
    "invert": InvertRequest,
    "reconstruct": ReconstructRequest,
    "interpolate": InterpolateRequest,
    "part-replace": PartReplaceRequest,
    "part-interpolate": PartInterpolateRequest,
    "part-regenerate": PartRegenerateRequest,
}
UPLOAD_JOB_TYPES = frozenset({"invert", "reconstruct"})
MANIPULATION_JOB_TYPES = frozenset(k for k, v in JOB_TYPES.items() if issubclass(v, ManipulationRequest))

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
    handle: str | None = Field(None, description="Shape handle '{job_id}.{k}': reuse this shape as a "
                                                 "manipulation source (while the result lives).")
    seed: int | None = None
    model: str | None = Field(None, description="The model whose worker made this shape.")
    alpha: float | None = Field(None, description="Interpolation weight (interpolate, part-interpolate).")
    vertices: int | None = None
    faces: int | None = None
    chamfer: float | None = None
    iso_level: float | None = Field(None, description=(
        "The iso level the surface was taken at: 0, or above it where join_gaps joined a shape in pieces."))
    frame: ResultFrame = Field("model", description=(
        "Where this result's mesh is: 'model' (the normalised frame: generated and manipulated shapes, image "
        "reconstructions, and uploads sent with frame=model) or 'input' (back onto the upload)."))
    model_from_input: list[list[float]] | None = Field(None, description=(
        "Invert and point-cloud reconstruct results: the 4x4 matrix M (row-major, acting on column vectors) with "
        "[x_model, 1] = M [x_input, 1], taking the upload's coordinates (node transforms applied) to the model "
        "frame: the up rotation, then centring and scaling. A frame='input' result is the model-frame mesh "
        "mapped by M^-1, so M maps it back; a frame='model' result maps onto the upload by M^-1."))
    up: UpAxis | None = Field(None, description="Invert results: the up axis the upload was read with (with "
                                                "up=auto, the one the model chose).")
    up_scores: dict[str, float] | None = Field(None, description=(
        "Invert results with up=auto: each up's score, the model's training loss with the shape read so (the "
        "lowest was chosen)."))


class JobInfo(BaseModel):
    """``GET /v1/jobs/{id}``."""

    id: str
    type: str
    status: JobStatus
    model: str | None = Field(None, description="The model the job runs on.")
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    queue_position: int | None = Field(None, description="Jobs of the same model ahead of this one while "
                                                          "queued (0 = next).")
    waiting_for_worker: bool = Field(False, description="Queued, and no live worker has the job's model "
                                                        "loaded: it runs once one does.")
    progress: Progress | None = None
    stages: list[Progress] = Field(default_factory=list, description=(
        "Every stage this attempt has passed through, in order, each with the last step reported: a client "
        "that looks (or subscribes to the events) late still sees what the job did."))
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


class ModelCard(BaseModel):
    """What a worker's model is and how it samples by default. The worker publishes it with its heartbeat,
    the API lists it, and :meth:`sampling` is the one place a job's unset sampler and steps are decided."""

    name: str
    version: str | None = Field(None, description="The model's version (from its config.json).")
    preset: str
    category: str
    resolution: int = Field(description="TSDF grid of the output meshes (N³).")
    levels: int
    coarse_size: int
    detail_size: int
    has_encoder: bool = Field(description="Whether the model can invert meshes and manipulate them.")
    has_detail: bool
    samplers: list[str]
    default_sampler: str
    sampler_steps: dict[str, int] = Field(description="Default steps per sampler (the model's own for its "
                                                      "default sampler).")
    detail_backend: str = "torch"
    precision: str = Field("fp32", description="fp32, or bf16 autocast of the network forwards.")
    reconstruct: list[str] = Field(default_factory=list, description=(
        "Input kinds POST /v1/reconstruct takes for this model: 'points' (a point cloud), 'image' (one view)."))
    join_gaps: float = Field(0.0, description="The model's default join_gaps for jobs that send none.")
    invert_mesh_upsample: int = Field(1, description="The model's default mesh_upsample for invert jobs that "
                                                     "send none (1: the grid's own marching cubes).")

    @property
    def default_steps(self) -> int:
        return self.sampler_steps[self.default_sampler]

    def sampling(self, request: JobRequest) -> tuple[str, int]:
        """``(sampler, steps)`` a job runs: the request's own, else its noise mode's sampler (invert and the
        manipulation types) or the model's default, with that sampler's default steps."""
        if isinstance(request, NoiseChoice):
            sampler = request.run_sampler()
        else:
            sampler = getattr(request, "sampler", None) or self.default_sampler
        steps = getattr(request, "steps", None)
        if steps is None and isinstance(request, InvertRequest) and request.noise == "inverted" \
                and request.inversion_iters != 0:
            return sampler, ITERATED_INVERSION_STEPS  # back in the inversion's own steps
        return sampler, int(steps if steps is not None else self.sampler_steps.get(sampler, self.default_steps))

    def joining(self, request: JobRequest) -> float:
        """The ``join_gaps`` a job meshes with: its own, else the model's."""
        return self.join_gaps if request.join_gaps is None else request.join_gaps


class ModelInfo(ModelCard):
    """A model the deployment knows (``GET /v1/models``): its card, as its workers last announced it, and
    where it runs now. It stays listed with ``workers: 0`` while no worker serves it."""

    workers: int = Field(0, description="Live workers with the model loaded.")
    devices: list[str] = Field(default_factory=list)
    default: bool = Field(False, description="Jobs that name no model run on this one.")


class ModelList(BaseModel):
    models: list[ModelInfo]
    default: str | None = Field(None, description="The model of jobs that name none (None: several are "
                                                  "known and none is configured, so jobs must name one).")
