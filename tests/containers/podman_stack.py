"""Helpers of tests/containers/: podman and podman-compose as subprocesses (with the configuration that
scripts/containers/env.sh wrote in build/podman/), the SDK's view of a deployment, and waiting on conditions
(never on a fixed time)."""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from service_fixtures import wait_until as poll_until

from wavediff.client import Client, JobInfo, JobStatus
from wavediff.client.errors import ServiceUnavailable

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "docker" / "compose.yaml"
IMAGE = os.environ.get("WAVEDIFF_IMAGE", "localhost/wavediff:cpu")
PODMAN_DIR = REPO / "build" / "podman"
TIMINGS = REPO / "build" / "logs" / "container-timings.txt"
T = TypeVar("T")


def record(line: str) -> None:
    """A measured time, appended to build/logs/container-timings.txt (docs/containers.md quotes them)."""
    TIMINGS.parent.mkdir(parents=True, exist_ok=True)
    with TIMINGS.open("a") as f:
        f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n")


def podman_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("CONTAINERS_CONF", str(PODMAN_DIR / "containers.conf"))
    env.setdefault("CONTAINERS_STORAGE_CONF", str(PODMAN_DIR / "storage.conf"))
    env.setdefault("CONTAINERS_REGISTRIES_CONF", str(PODMAN_DIR / "registries.conf"))
    return env


def run(cmd: list[str], check: bool = True, timeout: float = 300, env: dict[str, str] | None = None
        ) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, env=env or podman_env(), capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)}: exit {proc.returncode}\n{proc.stdout[-2000:]}\n"
                             f"{proc.stderr[-4000:]}")
    return proc


def podman(*args: str, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return run(["podman", *args], check=check, timeout=timeout)


def wait_until(predicate: Callable[[], T], timeout: float, what: str, interval: float = 0.5) -> T:
    """:func:`service_fixtures.wait_until` at podman's pace (a poll here is often a podman command)."""
    return poll_until(predicate, timeout, what, interval)


def hostname(container: str) -> str:
    return podman("inspect", "--format", "{{.Config.Hostname}}", container).stdout.strip()


def state(container: str) -> str:
    proc = podman("inspect", "--format", "{{.State.Status}}", container, check=False)
    return proc.stdout.strip() if proc.returncode == 0 else "gone"


def ready_workers(client: Client) -> int:
    """Live workers with their model loaded, as /readyz counts them (0 while it cannot say)."""
    try:
        return int(client.ready().get("workers", 0))
    except ServiceUnavailable:
        return 0


def job_info(client: Client, job_id: str) -> JobInfo | None:
    """The job's info, or None while the API cannot answer (Redis or the API restarting)."""
    try:
        return client.job(job_id).status()
    except ServiceUnavailable:
        return None


def wait_final(client: Client, ids: Iterable[str], timeout: float) -> dict[str, JobInfo]:
    """Every job's final info. A job the API no longer knows fails the test at once (JobNotFound)."""
    pending, done = list(ids), {}

    def all_final() -> bool:
        for job_id in list(pending):
            info = job_info(client, job_id)
            if info is None:
                return False
            if info.status.finished:
                done[job_id] = info
                pending.remove(job_id)
        return not pending

    wait_until(all_final, timeout, f"{len(pending)} job(s) to finish")
    return done


def assert_all_succeeded(done: dict[str, JobInfo]) -> None:
    failed = {k: (v.status.value, v.error) for k, v in done.items() if v.status is not JobStatus.succeeded}
    assert not failed, failed


class Compose:
    """docker/compose.yaml as one podman-compose project, its ${VARIABLES} from ``env`` (which names the
    published ``WAVEDIFF_PUBLISH``)."""

    def __init__(self, project: str, env: dict[str, str]) -> None:
        self.project = project
        self.env = {**podman_env(), **env}
        self.url = f"http://{env['WAVEDIFF_PUBLISH']}"  # ADDRESS:PORT the API is published on
        self.volumes_before = self.volumes()
        self.exe = os.environ.get("PODMAN_COMPOSE", str(REPO / "build" / "compose-venv" / "bin" / "podman-compose"))

    def __call__(self, *args: str, check: bool = True, timeout: float = 900) -> subprocess.CompletedProcess[str]:
        return run([self.exe, "-p", self.project, "-f", str(COMPOSE_FILE), *args], check=check,
                   timeout=timeout, env=self.env)

    def containers(self, service: str | None = None, running: bool = False) -> list[dict[str, Any]]:
        """``podman ps`` of the project's containers (of ``service``), by container number."""
        args = ["ps", "--format", "json", "--filter", f"label=io.podman.compose.project={self.project}"]
        if service:
            args += ["--filter", f"label=io.podman.compose.service={service}"]
        if not running:
            args.append("-a")
        found = json.loads(podman(*args).stdout or "[]")
        return sorted(found, key=number)

    def container(self, service: str) -> str:
        (only,) = self.containers(service)
        return str(only["Id"])

    def volumes(self) -> set[str]:
        return set(podman("volume", "ls", "--format", "{{.Name}}").stdout.split())

    def networks(self) -> set[str]:
        return {n for n in podman("network", "ls", "--format", "{{.Name}}").stdout.split()
                if n.startswith(f"{self.project}_")}

    def stop_for_good(self, container: str) -> None:
        """Stopped, and kept so whatever its restart policy (a killed container comes back by itself)."""
        def stopped() -> bool:
            podman("stop", "-t", "0", container, check=False)
            return state(container) in ("exited", "stopped")

        wait_until(stopped, 60, f"{container[:12]} to stay down")

    def scale_workers(self, n: int) -> None:
        """``up --scale worker=N``. podman-compose 1.6 only adds replicas: the ones numbered above N are
        then stopped (SIGTERM: each drains, finishing or handing back its batch) and removed, as
        ``docker compose up --scale`` does."""
        self("up", "-d", "--scale", f"worker={n}")
        extra = [str(c["Id"]) for c in self.containers("worker") if number(c) > n]
        if extra:
            podman("stop", "-t", "90", *extra, timeout=200)
            podman("rm", *extra)


def number(container: dict[str, Any]) -> int:
    return int((container.get("Labels") or {}).get("com.docker.compose.container-number", 0))
