"""Fixtures of the server's tests: a running server, a participant on its play websocket and a
pair of people in one session, each ended when the test ends (``tests/serverkit.py`` has the
functions they wrap, for tests that must end a server themselves)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from server.app import ServerOptions
from tests.serverkit import Pair, Player, join_pair, options, server


@dataclass(frozen=True)
class Served:
    """A server started for a test: its base URL and the options it runs with."""

    base: str
    opts: ServerOptions

    def recordings(self) -> list[Path]:
        """Its recordings so far (finished and partial trials), sorted."""
        return sorted(self.opts.recordings.rglob("*.jsonl.gz"))


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Callable[..., Served]]:
    """``serve(protocol_texts, **options)``: a server on those protocols (``options``:
    keywords of ``tests.serverkit.options``), recordings in ``tmp_path/recordings``; it stops
    when the test ends."""
    with ExitStack() as stack:
        def start(protocols: list[str], **kw: Any) -> Served:
            opts = options(tmp_path, protocols, **kw)
            return Served(stack.enter_context(server(opts)), opts)

        yield start


@pytest.fixture
def player() -> Iterator[Callable[..., Player]]:
    """``player(base, session, seat=0)``: a scripted participant on the play websocket of
    ``session`` (the server's answer to creating or joining it), closed when the test ends."""
    made: list[Player] = []

    def connect(base: str, session: dict[str, Any], seat: int = 0) -> Player:
        made.append(Player(base, session, seat))
        return made[-1]

    yield connect
    for p in made:
        p.close()


@pytest.fixture
def pair() -> Iterator[Callable[..., Pair]]:
    """``pair(base, protocol="pair", participant="P2", **body)``: a session of two people, the
    second joined by its code (``tests.serverkit.join_pair``), both closed when the test ends."""
    made: list[Pair] = []

    def join(base: str, *args: Any, **kw: Any) -> Pair:
        made.append(join_pair(base, *args, **kw))
        return made[-1]

    yield join
    for p in made:
        p.close()
