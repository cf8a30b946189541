"""A worker on another host needs only ``--redis-url``: end to end through a real redis-server that speaks
TLS only and wants an ACL user's password, with a CA made here (openssl), the API and a worker subprocess
given nothing but ``rediss://USER:PASSWORD@127.0.0.1:PORT/0?ssl_ca_certs=CA``.

And the ways it goes wrong: a wrong password or a certificate signed by a CA the client does not trust make
a worker print one line on stderr and exit 2 (no retry loop, no traceback), as does a password rotated under
a running worker, and make the API's /readyz answer 503 with the reason. Credentials and the CA also work
from WAVEDIFF_REDIS_* variables, and a client certificate (mutual TLS) from the URL.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import httpx
import pytest
import redis
from service_fixtures import ApiProcess, WorkerProcess, wait_until

from wavediff.client import Client, JobStatus
from wavediff.server.embedded import EmbeddedError, RedisServer, RedisTLS, ready_workers, worker_command
from wavediff.server.settings import ServerSettings
from wavediff.worker.protocol import DEFAULT_NAMESPACE
from wavediff.worker.settings import WorkerSettings

pytest_plugins = ["service_fixtures"]
pytestmark = pytest.mark.slow

USER = "wavediff"
# URL-hostile characters on purpose: the URL quotes them, Redis's ACL takes them as they are.
PASSWORD = "s3cret/with@odd:chars"
# What docs/kubernetes.md tells operators to grant the service's ACL user: its own keys, no admin commands.
ACL = f"~{DEFAULT_NAMESPACE}:* &* +@all -@dangerous"


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _ca(d: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.pem",
             "-days", "2", "-subj", f"/CN={name}", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)


def _signed(d: Path, name: str, ca: str, ext: str) -> None:
    (d / f"{name}.ext").write_text(ext)
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
             "-subj", f"/CN={name}", cwd=d)
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key", "-CAcreateserial",
             "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext", cwd=d)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA, a server certificate it signed for 127.0.0.1 and localhost, a client certificate it signed, and
    a second CA that signed nothing here (what an untrusted certificate looks like to a client)."""
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is not installed (apt-get install openssl)")
    d = tmp_path_factory.mktemp("pki")
    _ca(d, "ca")
    _ca(d, "other-ca")
    _signed(d, "server", "ca", "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                               "extendedKeyUsage=serverAuth\n")
    _signed(d, "client", "ca", "basicConstraints=CA:FALSE\nextendedKeyUsage=clientAuth\n")
    return d


def _start(server: RedisServer) -> RedisServer:
    try:
        return server.start()
    except EmbeddedError as exc:
        if "tls" in str(exc).lower():  # e.g. PyPI's redis-server build, without TLS
            pytest.skip(f"this redis-server cannot serve TLS: {exc}")
        raise


@pytest.fixture(scope="module")
def redis_server(redis_binary: str, pki: Path) -> Iterator[RedisServer]:
    """The module's Redis (the stack fixtures use it): TLS only, ACL user with a password, default user off."""
    server = _start(RedisServer(tls=RedisTLS(pki / "server.pem", pki / "server.key", pki / "ca.pem"),
                                username=USER, password=PASSWORD, acl=ACL))
    yield server
    server.stop()


def _url(server: RedisServer, user: str | None = USER, password: str | None = PASSWORD,
         ca: Path | None = None, query: str = "") -> str:
    auth = f"{quote(user or '', safe='')}:{quote(password, safe='')}@" if password is not None else ""
    params = [f"ssl_ca_certs={ca}"] if ca else []
    params += [query] if query else []
    return f"rediss://{auth}127.0.0.1:{server.port}/0" + (f"?{'&'.join(params)}" if params else "")


def test_the_server_really_wants_tls_and_the_password(redis_server: RedisServer, pki: Path) -> None:
    """Guards the tests below: they would pass vacuously against a Redis that asked for nothing."""
    good = redis.Redis.from_url(redis_server.url, socket_connect_timeout=5)
    assert good.ping() and good.acl_whoami() == USER
    with pytest.raises(redis.ConnectionError):  # plain RESP on the TLS port
        redis.Redis(port=redis_server.port, socket_connect_timeout=5, socket_timeout=5).ping()
    with pytest.raises(redis.AuthenticationError):
        redis.Redis.from_url(_url(redis_server, password=None, ca=pki / "ca.pem"), socket_connect_timeout=5).ping()
    with pytest.raises(redis.exceptions.NoPermissionError):  # the ACL: only the namespace's keys
        good.get("not-wavediff:key")
    good.close()


def test_generate_through_tls_and_acl_auth(make_stack: Any) -> None:
    """The API and a worker, each given only the rediss:// URL, run a generate job; the GLB loads."""
    stack = make_stack()
    stack.add_worker(wait=False)
    stack.wait_ready(1, timeout=300)  # generous bounds: a shared 2-core machine can be 5x oversubscribed
    with Client(stack.url, timeout=30) as client:
        assert client.ready()["status"] == "ready"
        job = client.generate(n=1, seed=3, steps=2)
        info = job.wait(timeout=300, progress=False)
        assert info.status is JobStatus.succeeded and info.model == "tiny"
        assert len(job.mesh(0).faces) > 0
    assert "Traceback" not in stack.workers[0].log_text()


def _worker_fails(url: str, model: Path) -> tuple[int, list[str]]:
    """Run a worker on ``url`` to its exit; its code and its stderr's lines."""
    proc = subprocess.run(worker_command(url, str(model), extra=["--threads", "1"]), cwd=tempfile.gettempdir(),
                          capture_output=True, text=True, timeout=300)  # a bound on a hang, not a wait
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


def test_a_wrong_password_makes_the_worker_say_so_once_and_exit(redis_server: RedisServer, pki: Path,
                                                                tiny_model: Path) -> None:
    code, lines = _worker_fails(_url(redis_server, password="not-the-password", ca=pki / "ca.pem"), tiny_model)
    assert code == 2, lines
    assert len(lines) == 1, lines
    assert "ERROR" in lines[0] and "refused this client's credentials" in lines[0]
    assert "not-the-password" not in lines[0] and f"{USER}:***@" in lines[0]  # the URL is shown, redacted


def test_an_untrusted_certificate_makes_the_worker_say_so_once_and_exit(redis_server: RedisServer, pki: Path,
                                                                        tiny_model: Path) -> None:
    code, lines = _worker_fails(_url(redis_server, ca=pki / "other-ca.pem"), tiny_model)
    assert code == 2, lines
    assert len(lines) == 1, lines
    assert "ERROR" in lines[0] and "TLS certificate this client does not trust" in lines[0]
    assert "ssl_ca_certs" in lines[0] and "WAVEDIFF_REDIS_CA" in lines[0]  # says how to fix it


def test_a_password_changed_under_a_running_worker_stops_it_with_one_line(redis_binary: str, pki: Path,
                                                                          tiny_model: Path, log_dir: Path) -> None:
    """The password rotated and the worker's connections dropped: on reconnecting it is refused, says so
    once and exits 2 (its supervisor restarts it with the new Secret) instead of retrying for ever."""
    server = _start(RedisServer(tls=RedisTLS(pki / "server.pem", pki / "server.key", pki / "ca.pem"),
                                username=USER, password=PASSWORD))  # +@all: this user may rotate its password
    worker = WorkerProcess(server.url, tiny_model, log_dir)
    try:
        wait_until(lambda: ready_workers(server.url) >= 1 or not worker.alive(), 300, "the worker to be ready")
        assert worker.alive(), worker.log_text()[-2000:]
        admin = redis.Redis.from_url(server.url, socket_connect_timeout=5)
        admin.execute_command("ACL", "SETUSER", USER, "resetpass", ">rotated-password")
        admin.execute_command("CLIENT", "KILL", "USER", USER)  # not this connection (SKIPME yes)
        admin.close()
        wait_until(lambda: not worker.alive(), 60, "the worker to exit")
        assert worker.proc.returncode == 2, worker.log_text()[-2000:]
        said = [line for line in worker.log_text().splitlines() if "refused this client's credentials" in line]
        assert len(said) == 1 and said[0].endswith("; stopping"), said
        assert "Traceback" not in worker.log_text()
    finally:
        worker.stop()
        server.stop()


def test_the_api_names_a_wrong_password_in_its_readiness(redis_server: RedisServer, pki: Path,
                                                         log_dir: Path) -> None:
    api = ApiProcess(_url(redis_server, password="not-the-password", ca=pki / "ca.pem"), log_dir)
    try:
        ready = httpx.get(f"{api.url}/readyz", timeout=10)
        assert ready.status_code == 503 and ready.json()["error_type"] == "redis_unavailable"
        assert "refused this client's credentials" in ready.json()["error"]
        assert str(redis_server.port) not in ready.json()["error"]  # callers are not told where Redis is
        said = [line for line in api.log.read_text().splitlines() if "refused this client's credentials" in line]
        assert said and said[0].startswith("error: Redis at rediss://wavediff:***@")  # at start-up, on stderr
    finally:
        api.stop()


def test_credentials_and_ca_from_the_environment(redis_server: RedisServer, pki: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """A URL without secrets plus WAVEDIFF_REDIS_USERNAME / _PASSWORD / _CA (a Kubernetes Secret as env):
    the worker's and the API's settings build clients that get in."""
    bare = _url(redis_server, password=None)
    monkeypatch.setenv("WAVEDIFF_REDIS_USERNAME", USER)
    monkeypatch.setenv("WAVEDIFF_REDIS_PASSWORD", PASSWORD)
    monkeypatch.setenv("WAVEDIFF_REDIS_CA", str(pki / "ca.pem"))
    worker = WorkerSettings.from_env(redis_url=bare)
    client = redis.Redis.from_url(bare, socket_connect_timeout=5, **worker.redis_options())
    assert client.acl_whoami() == USER
    client.close()
    assert ServerSettings.from_env(redis_url=bare).redis_options() == worker.redis_options()
    assert PASSWORD not in repr(worker)
    with pytest.raises(ValueError, match="needs a rediss://"):  # a CA with a plain URL is a mistake, said early
        WorkerSettings.from_env(redis_url="redis://127.0.0.1:6379/0")


def test_mutual_tls_client_certificate_from_the_url(redis_binary: str, pki: Path) -> None:
    """A Redis with ``tls-auth-clients yes`` wants a client certificate: redis-py takes it from the URL
    (``ssl_certfile`` / ``ssl_keyfile``), and the worker's settings keep it there."""
    tls = RedisTLS(pki / "server.pem", pki / "server.key", pki / "ca.pem", pki / "client.pem", pki / "client.key")
    server = _start(RedisServer(tls=tls))
    try:
        assert "ssl_certfile=" in server.url
        client = redis.Redis.from_url(server.url, socket_connect_timeout=5,
                                      **WorkerSettings(redis_url=server.url).validated().redis_options())
        assert client.ping()
        client.close()
        without = redis.Redis.from_url(_url(server, password=None, ca=pki / "ca.pem"), socket_connect_timeout=5,
                                       socket_timeout=5)
        with pytest.raises(redis.ConnectionError):
            without.ping()
        without.close()
    finally:
        server.stop()
