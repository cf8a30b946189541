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

# KEYS[1] the client's bucket; ARGV rate (tokens/s), burst. Redis's own clock, so API hosts may disagree.
TOKEN_BUCKET = """
local now_t = redis.call('TIME')
local now = tonumber(now_t[1]) * 1000 + math.floor(tonumber(now_t[2]) / 1000)
local rate, burst = tonumber(ARGV[1]), tonumber(ARGV[2])
local state = redis.call('HMGET', KEYS[1], 'tokens', 'ts')
local tokens = tonumber(state[1]) or burst
local ts = tonumber(state[2]) or now
tokens = math.min(burst, tokens + math.max(0, now - ts) * rate / 1000)
local wait_ms = 0
if tokens >= 1 then tokens = tokens - 1 else wait_ms = math.ceil((1 - tokens) * 1000 / rate) end
redis.call('HSET', KEYS[1], 'tokens', tostring(tokens), 'ts', now)
redis.call('PEXPIRE', KEYS[1], math.ceil(burst * 1000 / rate) + 1000)
return wait_ms
"""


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
    store = store_of(request)
    script = getattr(request.app.state, "rate_script", None)
    if script is None:
        script = request.app.state.rate_script = store.redis.register_script(TOKEN_BUCKET)
    wait_ms = int(await script(keys=[store.keys.rate(client_key(request))], args=[rate, burst]))
    if wait_ms > 0:
        seconds = max(1, math.ceil(wait_ms / 1000))
        raise RateLimited(f"over this client's rate limit of {rate:g} requests/s (burst {burst}); retry in "
                          f"{seconds} s", headers={"Retry-After": str(seconds)})
