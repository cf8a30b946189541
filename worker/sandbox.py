"""The upload stage (mesh file → TSDF) in a child process with a time and a memory budget.

Parsing an uploaded file and computing its distance field is the one stage whose cost the upload
decides, and numba kernels and C parsers cannot be interrupted from Python. So a worker runs that stage
in a long-lived child (spawned once, kept warm between jobs) whose address space is capped with
``RLIMIT_AS``; a call that outlives its time budget kills the child, and the next call starts a new one.
Either way the job fails with a reason and the worker, its model and its other jobs are untouched. The
child imports numpy, trimesh and numba, never torch, so the cap measures the upload's own cost.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

from wavediff.client.errors import ERROR_CLASSES, InvalidMesh, MeshTooComplex
from wavediff.worker.protocol import die_with_parent

if TYPE_CHECKING:  # pragma: no cover
    from wavediff.models.representation import Interior
    from wavediff.models.representation.upload import MeshVolume

log = logging.getLogger("wavediff.worker.sandbox")

VolumeFn = Callable[..., "MeshVolume"]
"""``(data, file_type, resolution, clip, max_faces=None, timeout_s=None, interior="faces", up="+y")
-> MeshVolume``: an upload's conversion, in this process (:func:`in_process_volume`) or in a :class:`MeshSandbox`."""


@dataclass(frozen=True)
class SandboxLimits:
    memory_mb: float = 4096.0  # address space of the child; 0 = no cap
    timeout_s: float = 120.0  # per mesh; 0 = no limit
    threads: int = 0  # numba threads in the child; 0 = numba's default


def _child(conn: Connection, limits: SandboxLimits) -> None:
    """The child's loop: one request (data, file_type, resolution, clip, max_faces, interior, up) → one reply."""
    die_with_parent()
    if limits.memory_mb > 0:
        import resource

        cap = int(limits.memory_mb * 2**20)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    from wavediff.models.representation import tsdf
    from wavediff.models.representation.upload import mesh_volume

    if limits.threads:
        tsdf.set_threads(limits.threads)
    tsdf.warm_up()
    conn.send(("ready",))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        try:
            conn.send(("ok", mesh_volume(*request)))
        except MemoryError:
            conn.send(("memory",))
        except Exception as exc:
            error_type = getattr(type(exc), "error_type", None)
            if isinstance(error_type, str):
                conn.send(("error", error_type, str(exc)))
            else:
                conn.send(("internal", f"{type(exc).__name__}: {exc}"))


class MeshSandbox:
    """``volume(data, ...)`` runs :func:`wavediff.models.representation.upload.mesh_volume` in the child.

    Thread-safe (one call at a time); ``start`` spawns and warms the child ahead of the first job."""

    def __init__(self, limits: SandboxLimits | None = None) -> None:
        self.limits = limits or SandboxLimits()
        self._proc: Any = None
        self._conn: Connection | None = None
        self._lock = threading.Lock()
        self.restarts = 0

    def start(self, timeout_s: float = 120.0) -> None:
        with self._lock:
            self._ensure(timeout_s)

    def _ensure(self, timeout_s: float) -> Connection:
        if self._proc is not None and self._proc.is_alive() and self._conn is not None:
            return self._conn
        self._kill()
        ctx = mp.get_context("spawn")  # never fork a process that holds torch's threads
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child, self.limits), name="wavediff-mesh", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        if not parent.poll(timeout_s):
            self._kill()
            raise RuntimeError(f"the mesh sandbox did not start within {timeout_s:g} s")
        try:
            parent.recv()
        except EOFError:
            code = self._proc.exitcode
            self._kill()
            raise RuntimeError(f"the mesh sandbox exited while starting (exit code {code}); is the memory "
                               f"budget of {self.limits.memory_mb:g} MB too small?") from None
        return parent

    def volume(self, data: bytes, file_type: str | None, resolution: int, clip: float,
               max_faces: int | None = None, timeout_s: float | None = None, interior: Interior = "faces",
               up: str = "+y") -> MeshVolume:
        """The upload's TSDF and surface sample, or :class:`MeshTooComplex` / :class:`InvalidMesh`."""
        limit = self.limits.timeout_s if timeout_s is None else timeout_s
        if self.limits.timeout_s > 0:
            limit = min(limit, self.limits.timeout_s)
        with self._lock:
            conn = self._ensure(timeout_s=120.0)
            t0 = time.monotonic()
            conn.send((data, file_type, resolution, clip, max_faces, interior, up))
            if not conn.poll(limit if limit > 0 else None):
                self._kill()
                raise MeshTooComplex(
                    f"converting the mesh took longer than this worker's limit of {limit:g} s, because it has "
                    "too many faces or faces that span the whole shape; simplify it (e.g. decimate to under "
                    "200,000 faces) and upload it again")
            try:
                reply = conn.recv()
            except (EOFError, OSError):
                code = self._proc.exitcode if self._proc is not None else None
                self._kill()
                log.warning("mesh sandbox died after %.1f s (exit code %s)", time.monotonic() - t0, code)
                raise MeshTooComplex(self._memory_message() if code in (-9, 137) else
                                     f"the mesh parser crashed on this file (exit code {code}); the file is "
                                     "probably damaged") from None
        if reply[0] == "ok":
            return reply[1]
        if reply[0] == "memory":
            raise MeshTooComplex(self._memory_message())
        if reply[0] == "error":
            raise ERROR_CLASSES.get(reply[1], InvalidMesh)(reply[2])
        log.error("mesh sandbox: %s", reply[1])  # a bug, not the file's fault
        raise RuntimeError(f"mesh conversion failed: {reply[1]}")

    def _memory_message(self) -> str:
        return (f"converting the mesh needed more than this worker's memory budget of {self.limits.memory_mb:g} MB; "
                "simplify it (fewer faces) and upload it again")

    def _kill(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
                self.restarts += 1
            self._proc.join(timeout=5)
            self._proc = None

    def close(self) -> None:
        with self._lock:
            self._kill()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None


def in_process_volume(data: bytes, file_type: str | None, resolution: int, clip: float,
                      max_faces: int | None = None, timeout_s: float | None = None, interior: Interior = "faces",
                      up: str = "+y") -> MeshVolume:
    """The same stage in this process, without budgets: for tests, the CLI and ``--mesh-sandbox off``."""
    from wavediff.models.representation.upload import mesh_volume

    return mesh_volume(data, file_type, resolution, clip, max_faces, interior, up)

