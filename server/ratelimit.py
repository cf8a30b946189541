"""Per-client rate limit: a token bucket per client in Redis (one Lua call per request, shared by every
API process of a deployment), answering 429 ``rate_limited`` with Retry-After. Off by default
(``WAVEDIFF_RATE_LIMIT_PER_S=0``).

A client is its API key (hashed) when it sends one, else its address: behind one shared key, set the
limit per key at the proxy instead.
"""

from __future__ import annotations

import hashlib
import math

from fastapi import Request

from wavediff.client.errors import RateLimited
from wavediff.server.deps import settings_of, store_of


def client_key(request: Request) -> str:
    token = request.headers.get("authorization", "")
    if token:
        return "key:" + hashlib.sha256(token.encode()).hexdigest()[:24]
    return "addr:" + (request.client.host if request.client else "unknown")


async def rate_limit(request: Request) -> None:
    """A dependency of every /v1 route: spend one token of this client's bucket, or raise 429."""
    settings = settings_of(request)
    rate = settings.rate_limit_per_s
    if rate <= 0:
        return
    burst = settings.rate_limit_burst or max(1, math.ceil(2 * rate))
    wait_ms = await store_of(request).spend_token(client_key(request), rate, burst)
    if wait_ms > 0:
        seconds = max(1, math.ceil(wait_ms / 1000))
        raise RateLimited(f"over this client's rate limit of {rate:g} requests/s (burst {burst}); retry in "
                          f"{seconds} s", headers={"Retry-After": str(seconds)})
