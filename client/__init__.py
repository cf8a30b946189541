"""wavediff client SDK and wire contract (pydantic + httpx only; never torch or fastapi).

>>> from client import Client
>>> with Client("http://127.0.0.1:8000") as c:
...     job = c.generate(n=1, seed=7)
...     job.wait()
...     job.save("chair.glb")
"""

from client.contract import (
    JOB_TYPES,
    GenerateRequest,
    InvertRequest,
    JobCreated,
    JobInfo,
    JobStatus,
    ModelInfo,
    Progress,
    ResultInfo,
)
from client.errors import ERROR_CLASSES, WavediffAPIError
from client.sdk import AsyncClient, AsyncJob, Client, Job

__all__ = [
    "ERROR_CLASSES",
    "JOB_TYPES",
    "AsyncClient",
    "AsyncJob",
    "Client",
    "GenerateRequest",
    "InvertRequest",
    "Job",
    "JobCreated",
    "JobInfo",
    "JobStatus",
    "ModelInfo",
    "Progress",
    "ResultInfo",
    "WavediffAPIError",
]
