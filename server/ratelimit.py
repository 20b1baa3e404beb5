"""Rate limits: token buckets for a play socket's messages, its error replies, and each client's
new-session and join requests.

A ``TokenBucket`` holds up to ``burst`` tokens and gains ``rate`` a second; each allowed event
takes one. ``paced`` is the FastAPI dependency that limits ``POST /api/sessions`` and
``POST /api/join`` per client address.
"""

from __future__ import annotations

import time

from fastapi import HTTPException, Request

__all__ = ["ERROR_REPLIES", "MAX_CLIENTS", "POSTS_PER_MINUTE", "RATE_LIMIT", "ClientBuckets",
           "TokenBucket", "paced"]

RATE_LIMIT = 240.0
"""Play-socket messages per second a page may send (a burst of as many is allowed); a page
sends at most 60 pointer or stick updates a second plus its key events."""
ERROR_REPLIES = 20.0
"""Error replies per second a connection may get (a flood of bad messages gets this many,
and the rest are only counted and logged)."""
POSTS_PER_MINUTE = 30
"""New-session and join requests a client (by address) may make per minute."""
MAX_CLIENTS = 4096
"""Client addresses whose buckets are kept before the quiet ones are dropped."""


class TokenBucket:
    """``rate`` events per second, in bursts of up to ``burst``; ``dropped`` counts refusals."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = rate, burst
        self.tokens = burst
        self.last = time.monotonic()
        self.dropped = 0

    def allow(self) -> bool:
        """Take a token if there is one (True), else count the event as dropped (False)."""
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.dropped += 1
        return False


class ClientBuckets:
    """One bucket per client address, ``POSTS_PER_MINUTE`` a minute each. Past
    ``MAX_CLIENTS`` addresses, the buckets that have filled up again (their clients have been
    quiet for a minute: a new bucket would be the same) are dropped, so requests from many
    addresses cannot grow it without bound."""

    def __init__(self) -> None:
        self.buckets: dict[str, TokenBucket] = {}

    def allow(self, host: str) -> bool:
        """Whether the client at ``host`` may make one more request now."""
        if host not in self.buckets and len(self.buckets) >= MAX_CLIENTS:
            now = time.monotonic()
            for h, b in list(self.buckets.items()):
                if b.tokens + (now - b.last) * b.rate >= b.burst:
                    del self.buckets[h]
        bucket = self.buckets.setdefault(
            host, TokenBucket(POSTS_PER_MINUTE / 60.0, POSTS_PER_MINUTE))
        return bucket.allow()


def paced(request: Request) -> None:
    """At most ``POSTS_PER_MINUTE`` session or join requests a minute per client (429): a
    flood can neither fill the server nor guess join codes. The buckets are the app's
    (``app.state.buckets``)."""
    host = request.client.host if request.client else "?"
    if not request.app.state.buckets.allow(host):
        raise HTTPException(429, f"too many requests: at most {POSTS_PER_MINUTE} a minute")
