"""Several models in one worker process (``wavediff worker --model a --model b``).

A worker process costs about 300 MB of PSS for Python and torch and 170 MB for its upload sandbox, while a
``cpu``-preset model's weights are 5-21 MB (``benchmarks/bench_serve_memory.py``). So small models share a
process: one :class:`~wavediff.worker.service.Worker` per model, each in its own thread with its own
stream, heartbeat and batching (a batch never mixes models), all sharing the torch runtime, one upload
sandbox and one compute lock, so that one batch runs at a time, as in a single-model worker.
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import threading
from typing import Any

from wavediff.worker.protocol import model_name
from wavediff.worker.sandbox import MeshSandbox, SandboxLimits
from wavediff.worker.service import Worker
from wavediff.worker.settings import WorkerSettings

log = logging.getLogger("wavediff.worker")


class SharedWorker:
    def __init__(self, settings: WorkerSettings, models: list[str]) -> None:
        names = [model_name(m) for m in models]
        if len(set(names)) != len(names):
            raise ValueError(f"each model once: {', '.join(names)}")
        self.sandbox = (MeshSandbox(SandboxLimits(settings.mesh_memory_mb, settings.mesh_timeout_s, settings.threads))
                        if settings.mesh_sandbox else None)
        compute = threading.Lock()
        self.workers = [Worker(dataclasses.replace(settings, model=m), sandbox=self.sandbox, compute=compute)
                        for m in models]
        self.codes: list[int] = []

    def run(self) -> int:
        """Serve every model until stopped; exits non-zero, stopping the others, when one cannot serve."""
        self._install_signals()
        if self.sandbox is not None:
            self.sandbox.start()
        threads = [threading.Thread(target=self._serve, args=(w,), name=f"worker-{w.model}") for w in self.workers]
        try:
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        finally:
            if self.sandbox is not None:
                self.sandbox.close()
        return max(self.codes, default=0)

    def _serve(self, worker: Worker) -> None:
        code = worker.run()
        self.codes.append(code)
        if code:  # a model that cannot load takes the process down, as a single-model worker would
            log.error("model %s stopped with code %d; stopping the others", worker.model, code)
            self.stop(abort=True)

    def stop(self, abort: bool = False) -> None:
        for w in self.workers:
            w.stop(abort)

    def _install_signals(self) -> None:
        def handler(signum: int, _frame: Any) -> None:
            log.info("signal %d: %s", signum, "stopping every model")
            self.stop()

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)
