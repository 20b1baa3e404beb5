"""Join codes: how a second person finds a human–human session, once.

A code is ``TAG_CHARS`` + ``SECRET_CHARS`` characters of ``ALPHABET`` (32 symbols, 5 bits
each; no 0, 1, I or O to misread), shown as two groups of five: ``K7QM2-X9CTP``. The first
``TAG_CHARS`` (the tag, 10 bits) only say which session a guess is aimed at; the other
``SECRET_CHARS`` (40 bits) are the secret. A code is compared whole, in constant time
(``hmac.compare_digest``), and works once: the seat it gives is bound to its key from then
on (``server.coplay.CoPlay.join``). A wrong guess counts against the sessions whose tag it
names, whatever address it came from; after ``JOIN_FAILURES`` of them a session's code is
replaced by a new one, which its participant's page shows.

With 2⁴⁰ secrets and ``JOIN_FAILURES`` guesses per code, a guess succeeds with a chance of
about 1 in 10¹¹ per code, however many addresses make the guesses.
"""

from __future__ import annotations

import hmac
import secrets

__all__ = ["ALPHABET", "JOIN_FAILURES", "SECRET_CHARS", "TAG_CHARS", "matches", "new_code",
           "normalise", "tag"]

ALPHABET = "23456789ABCDEFGHJKLMNPQRSTUVWXYZ"
"""The code's symbols: digits and capitals without 0, 1, I and O (32, so 5 bits each)."""
TAG_CHARS = 2
"""Leading symbols that name the session a guess is aimed at (not secret)."""
SECRET_CHARS = 8
"""Symbols of the secret: 40 bits."""
JOIN_FAILURES = 10
"""Wrong guesses aimed at one session (from any addresses) before its code is replaced."""
_LENGTH = TAG_CHARS + SECRET_CHARS


def _shown(raw: str) -> str:
    """The code as people see it: two groups of five."""
    return f"{raw[:5]}-{raw[5:]}"


def new_code() -> str:
    """A fresh code, as shown (``XXXXX-XXXXX``)."""
    return _shown("".join(secrets.choice(ALPHABET) for _ in range(_LENGTH)))


def normalise(text: str) -> str | None:
    """A typed code as shown (upper case, spaces and dashes anywhere), or None if it cannot be
    one (wrong length or a symbol not in ``ALPHABET``)."""
    raw = "".join(c for c in text.upper() if c not in " -")
    if len(raw) != _LENGTH or any(c not in ALPHABET for c in raw):
        return None
    return _shown(raw)


def tag(code: str) -> str:
    """The part of a code (as shown) that names its session."""
    return code[:TAG_CHARS]


def matches(code: str, given: str) -> bool:
    """Whether ``given`` (normalised) is ``code``, compared in constant time."""
    return hmac.compare_digest(code.encode(), given.encode())
