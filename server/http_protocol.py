"""uvicorn's HTTP protocols with a deadline for each request head (slowloris).

uvicorn 0.57 closes a connection that is idle between requests (``timeout_keep_alive``), but not one that
has sent part of a request head and then trickles or stops: such connections stay open for ever, and
enough of them exhaust file descriptors. The mixin gives every request head ``head_timeout`` seconds
from its first byte (from the connection's opening, for the first request) and closes the connection
when it is not complete by then. Bodies are bounded by :class:`wavediff.server.limits.BodySizeLimit`.

Both of uvicorn's parsers get it: httptools (C; the default, installed with the server extra) and h11
(pure Python; ``serve --http-parser h11``). With uvloop (also in the server extra, which uvicorn then
uses), the API's CPU per request at 150 requests/s was 3.38 ms against 4.10 ms on asyncio + h11, and
3.31 ms with hiredis as well (x0.81), in three interleaved rounds on a 2-core AMD EPYC
(``benchmarks/bench_api_server_cpu.py``, ``docs/reliability.md``, Load). The mixin uses only what both
protocol classes share: ``cycle``, ``transport``, ``loop`` and ``logger``.
"""

from __future__ import annotations

import asyncio
import importlib.util
from typing import Any

from uvicorn.protocols.http.h11_impl import H11Protocol

DEFAULT_HEAD_TIMEOUT_S = 10.0
PARSERS = ("auto", "httptools", "h11")


class HeadTimeout:
    """Mixin for a uvicorn HTTP protocol class (listed first among the bases)."""

    head_timeout: float = DEFAULT_HEAD_TIMEOUT_S
    cycle: Any
    transport: Any
    loop: Any
    logger: Any

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._head_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:
        super().connection_made(transport)  # type: ignore[misc]
        self._arm()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)  # type: ignore[misc]
        if self._in_request():
            self._disarm()
        elif self._head_timer is None and not self.transport.is_closing():
            self._arm()  # the first bytes of the next request head

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)  # type: ignore[misc]

    def _in_request(self) -> bool:
        return self.cycle is not None and not self.cycle.response_complete

    def _arm(self) -> None:
        self._head_timer = self.loop.call_later(self.head_timeout, self._head_timed_out)

    def _disarm(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if not self._in_request() and not self.transport.is_closing():
            self.logger.info("closing a connection whose request head took over %g s", self.head_timeout)
            self.transport.close()


def resolved_parser(parser: str) -> str:
    """``auto``: httptools where it is installed, else h11 (uvicorn's own choice for ``http="auto"``)."""
    if parser not in PARSERS:
        raise ValueError(f"parser must be one of {PARSERS}")
    if parser == "auto":
        return "httptools" if importlib.util.find_spec("httptools") else "h11"
    return parser


def protocol_with(head_timeout: float, parser: str = "auto") -> type:
    """The protocol class for ``uvicorn.Config(http=...)`` with this deadline, on ``parser``'s protocol."""
    base: type = H11Protocol
    if resolved_parser(parser) == "httptools":
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

        base = HttpToolsProtocol
    return type(f"HeadTimeout{base.__name__}", (HeadTimeout, base), {"head_timeout": head_timeout})
