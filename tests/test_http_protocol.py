"""The request-head deadline (slowloris) on both of uvicorn's parsers, on a bare ASGI app in this process.

The full-stack version (``tests/test_e2e_hostile.py``) runs against serve's default parser only."""

from __future__ import annotations

import importlib.util
import socket
import threading
import time
from collections.abc import Iterator
from http.client import HTTPConnection

import pytest
import uvicorn

from wavediff.server.http_protocol import protocol_with, resolved_parser

TIMEOUT_S = 1.0


async def app(scope: dict, receive: object, send: object) -> None:  # type: ignore[type-arg]
    if scope["type"] != "http":
        return
    await send({"type": "http.response.start", "status": 200, "headers": [(b"content-length", b"2")]})  # type: ignore[operator]
    await send({"type": "http.response.body", "body": b"ok"})  # type: ignore[operator]


@pytest.fixture(params=["httptools", "h11"])
def server(request: pytest.FixtureRequest) -> Iterator[int]:
    if request.param == "httptools":
        pytest.importorskip("httptools")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cls = protocol_with(TIMEOUT_S, request.param)
    assert cls.__mro__[2].__name__ == ("HttpToolsProtocol" if request.param == "httptools" else "H11Protocol")
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, http=cls, log_level="warning",
                                        timeout_keep_alive=30))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not srv.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert srv.started, "uvicorn did not start within 60 s"
    yield port
    srv.should_exit = True
    thread.join(10)


def test_half_sent_heads_are_closed_and_keep_alive_is_not(server: int) -> None:
    half = socket.create_connection(("127.0.0.1", server), timeout=5)
    half.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")
    silent = socket.create_connection(("127.0.0.1", server), timeout=5)
    kept = HTTPConnection("127.0.0.1", server, timeout=5)
    kept.request("GET", "/")
    assert kept.getresponse().read() == b"ok"
    idle_since = time.monotonic()
    for s in (half, silent):
        s.settimeout(60)  # a wait for the close, however late the server's timer runs
        assert s.recv(1) == b""  # closed by the server
        s.close()
    time.sleep(max(0.0, idle_since + TIMEOUT_S + 0.5 - time.monotonic()))  # kept idle past the head timeout
    kept.request("GET", "/")  # an idle keep-alive connection between requests stays open
    assert kept.getresponse().read() == b"ok"
    kept.close()


def test_unknown_parser_is_refused() -> None:
    with pytest.raises(ValueError, match="parser must be one of"):
        protocol_with(1.0, "llhttp")


def test_auto_is_httptools_where_installed_else_h11(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("httptools")
    assert resolved_parser("auto") == "httptools" and protocol_with(1.0).__mro__[2].__name__ == "HttpToolsProtocol"
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "httptools" else real(name, *a))
    assert resolved_parser("auto") == "h11" and protocol_with(1.0).__mro__[2].__name__ == "H11Protocol"


@pytest.mark.parametrize(("option", "value"), [("--loop", "trio"), ("--http-parser", "llhttp")])
def test_serve_refuses_an_unknown_loop_or_parser(option: str, value: str) -> None:
    from typer.testing import CliRunner

    from wavediff.cli import app

    result = CliRunner().invoke(app, ["serve", "--redis-url", "redis://127.0.0.1:1", option, value])
    assert result.exit_code == 2 and value in result.output and "is not one of" in result.output
