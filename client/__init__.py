"""wavediff client SDK and wire contract (pydantic + httpx only; never torch or fastapi).

>>> from client import Client
>>> with Client("http://127.0.0.1:8000") as c:
...     job = c.generate(n=1, seed=7)
...     job.wait()
...     job.save("chair.glb")
"""

from wavediff.client.contract import (
    JOB_TYPES,
    GenerateRequest,
    InterpolateRequest,
    InvertRequest,
    JobCreated,
    JobInfo,
    JobStatus,
    ModelInfo,
    PartInterpolateRequest,
    PartRegenerateRequest,
    PartReplaceRequest,
    Progress,
    ReconstructRequest,
    ResultInfo,
)
from wavediff.client.errors import ERROR_CLASSES, WavediffAPIError
from wavediff.client.sdk import AsyncClient, AsyncJob, Client, Job, mesh_source

__all__ = [
    "ERROR_CLASSES",
    "JOB_TYPES",
    "AsyncClient",
    "AsyncJob",
    "Client",
    "GenerateRequest",
    "InterpolateRequest",
    "InvertRequest",
    "ReconstructRequest",
    "Job",
    "JobCreated",
    "JobInfo",
    "JobStatus",
    "ModelInfo",
    "PartInterpolateRequest",
    "PartRegenerateRequest",
    "PartReplaceRequest",
    "Progress",
    "ResultInfo",
    "WavediffAPIError",
    "mesh_source",
]
