"""The image on its own (`podman run -p`): the default command, embedded `wavediff serve` (its own
redis-server and a worker per bundled model), serves a generate job through the SDK; it runs as a non-root
user on a read-only root filesystem with only /tmp writable (what `docker run --read-only --tmpfs /tmp`
gives); its HEALTHCHECK passes under podman; and nothing of the build's CA bundle or pip/npm index settings
is left in it. The OCI archive that `make container-image` writes holds the same image."""

from __future__ import annotations

import json
import os
import re
import tarfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from podman_stack import IMAGE, REPO, podman, ready_workers, record, state, wait_until

from wavediff.client import Client
from wavediff.server.embedded import free_port

pytestmark = pytest.mark.slow

ARCHIVE = REPO / "build" / "images" / "wavediff-cpu.tar"
# The machine's own CA certificates (the TLS proxy's among them): what the build saw as a secret.
LOCAL_CAS = sorted(Path("/usr/local/share/ca-certificates").glob("**/*.crt"))
INDEX_SETTINGS = ("PIP_CERT", "PIP_INDEX_URL", "PIP_EXTRA_INDEX_URL", "PIP_FIND_LINKS", "PIP_TRUSTED_HOST",
                  "PIP_CONFIG_FILE", "NPM_CONFIG_CAFILE", "NPM_CONFIG_REGISTRY", "NODE_EXTRA_CA_CERTS",
                  "REQUESTS_CA_BUNDLE", "SSL_CERT_FILE", "CURL_CA_BUNDLE")
CONFIG_NAMES = {"pip.conf", "pip.ini", ".npmrc", "npmrc", ".pypirc"}


@pytest.fixture(scope="module")
def embedded() -> Iterator[tuple[str, Client]]:
    name, port = f"wavediff-test-embedded-{os.getpid()}", free_port()
    podman("rm", "-f", name, check=False)
    t0 = time.monotonic()
    podman("run", "-d", "--name", name, "--read-only", "--read-only-tmpfs=false", "--tmpfs", "/tmp:rw,mode=1777",
           "-p", f"127.0.0.1:{port}:8000", "-e", "WAVEDIFF_THREADS=1", IMAGE)
    client = Client(f"http://127.0.0.1:{port}", timeout=60)
    try:
        def all_models_ready() -> bool:
            assert state(name) == "running", podman("logs", name, check=False).stderr[-4000:]
            if not ready_workers(client):
                return False
            return all(m["ready"] for m in client.ready()["models"].values())

        wait_until(all_models_ready, 600, "embedded serve's workers to load their models")
        record(f"podman run -> /readyz (every bundled model ready): {time.monotonic() - t0:.1f} s")
        yield name, client
    finally:
        client.close()
        podman("rm", "-f", "-t", "10", name, check=False)


def test_embedded_serve_runs_a_generate_job(embedded: tuple[str, Client]) -> None:
    _, client = embedded
    job = client.generate(n=1, seed=11, steps=2)
    info = job.wait(timeout=300, progress=False)
    mesh = job.mesh()
    assert len(mesh.vertices) > 0 and len(mesh.faces) > 0, info
    assert info.results and info.results[0].faces == len(mesh.faces)


def test_runs_as_non_root_on_a_read_only_root(embedded: tuple[str, Client]) -> None:
    name, _ = embedded
    assert podman("exec", name, "id", "-u").stdout.strip() == "10001"
    assert podman("inspect", "--format", "{{.HostConfig.ReadonlyRootfs}}", name).stdout.strip() == "true"
    # every process of the container (serve, redis-server, the workers, the upload sandboxes) is that user
    users = set(podman("top", name, "user").stdout.split()[1:])
    assert users == {"wavediff"}, users
    for path in ("/opt/wavediff/x", "/home/wavediff/x", "/data/x"):
        denied = podman("exec", name, "touch", path, check=False)
        assert denied.returncode != 0 and "Read-only file system" in denied.stderr, (path, denied.stderr)
    podman("exec", name, "touch", "/tmp/x")


def test_healthcheck_passes_under_podman(embedded: tuple[str, Client]) -> None:
    name, _ = embedded
    inspect = json.loads(podman("image", "inspect", IMAGE).stdout)[0]
    assert "/readyz" in " ".join(inspect["Healthcheck"]["Test"])
    # No systemd here, so podman schedules no health timer: the check is run on demand, as its timer would.
    check = podman("healthcheck", "run", name, check=False)
    assert check.returncode == 0, (check.stdout, check.stderr)
    assert podman("inspect", "--format", "{{.State.Health.Status}}", name).stdout.strip() == "healthy"


def test_no_ca_bundle_or_index_settings_in_the_image() -> None:
    inspect = json.loads(podman("image", "inspect", IMAGE).stdout)[0]
    env = {e.split("=", 1)[0] for e in inspect["Config"].get("Env") or []}
    assert not env & set(INDEX_SETTINGS), env & set(INDEX_SETTINGS)
    # build arguments are recorded in the history: no certificate and no URL with a user or password there
    history = podman("history", "--no-trunc", "--format", "{{.CreatedBy}}", IMAGE).stdout
    assert "BEGIN CERTIFICATE" not in history
    assert not re.search(r"://[^/\s@]+@", history), "a URL with credentials in the image's history"
    # Each local CA's body, a line from inside its base64 (the same bytes in any bundle that holds it).
    needles = []
    for crt in LOCAL_CAS:
        lines = [ln for ln in crt.read_text().splitlines() if ln and not ln.startswith("-----")]
        if len(lines) > 4:
            needles.append(lines[len(lines) // 2].encode())
    root = Path(podman("image", "mount", IMAGE).stdout.strip())
    try:
        found_ca, found_config = [], []
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = [d for d in dirnames if not (Path(dirpath) / d).is_symlink()]
            for fname in filenames:
                path = Path(dirpath) / fname
                if fname in CONFIG_NAMES:
                    found_config.append(str(path.relative_to(root)))
                if not needles or path.is_symlink() or not path.is_file() or path.stat().st_size > 4 << 20:
                    continue
                data = path.read_bytes()
                if any(n in data for n in needles):
                    found_ca.append(str(path.relative_to(root)))
        assert (root / "opt/wavediff/bin/wavediff").is_file(), "not the image's filesystem"
        assert not found_ca, f"the build's CA certificate is in the image: {found_ca}"
        assert not found_config, f"pip/npm configuration in the image: {found_config}"
        secrets = root / "run" / "secrets"
        assert not secrets.exists() or not any(p.is_file() and p.stat().st_size for p in secrets.rglob("*"))
    finally:
        podman("image", "unmount", IMAGE, check=False)
    if not needles:
        pytest.skip("no CA certificate in /usr/local/share/ca-certificates to look for (config files checked)")


def test_oci_archive_holds_the_image() -> None:
    assert ARCHIVE.is_file(), "make container-image writes it"
    inspect = json.loads(podman("image", "inspect", IMAGE).stdout)[0]
    with tarfile.open(ARCHIVE) as tar:
        def blob(digest: str) -> dict:
            f = tar.extractfile(f"blobs/sha256/{digest.split(':', 1)[1]}")
            assert f is not None
            return json.load(f)

        index = json.load(tar.extractfile("index.json"))  # type: ignore[arg-type]
        (entry,) = index["manifests"]
        assert entry["annotations"]["org.opencontainers.image.ref.name"] == IMAGE
        manifest = blob(entry["digest"])
        config = blob(manifest["config"]["digest"])
    assert len(manifest["layers"]) == len(inspect["RootFS"]["Layers"])
    for key in ("User", "Entrypoint", "Cmd", "ExposedPorts"):
        assert config["config"].get(key) == inspect["Config"].get(key), key
