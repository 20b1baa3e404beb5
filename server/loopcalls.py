"""Calls from other threads into an asyncio event loop: many calls, one wake-up of the loop.

``loop.call_soon_threadsafe`` wakes the loop for every call: a write to the loop's self-pipe,
a system call during which the calling thread lets go of the interpreter lock, which the
loop's thread then takes. A worker clock's pass that sent each of 16 trials' tabs and pages
their frames so woke its loop some 32 times, and after each wake-up the clock's thread could
wait for the loop's thread to give the lock back (up to the interpreter's switch interval,
5 ms) before it went on to its next trial (issue 25).

``LoopCalls.post`` queues a call for its loop and wakes the loop only if no wake-up is pending
already; a thread that makes many calls in a row holds them (``held``: the worker clock's
pass) and wakes each loop once, at the end. Calls run in the loop's thread in the order they
were posted, each on its own: one that raises is logged and the others still run.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["LoopCalls", "held", "loop_calls"]

log = logging.getLogger("herding.server")

_held = threading.local()
"""``pending``: while a thread is in ``held``, the ``LoopCalls`` it posted to, to wake at the
end (absent or None outside)."""
_every: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, LoopCalls] = (
    weakref.WeakKeyDictionary())
_every_lock = threading.Lock()


class LoopCalls:
    """The calls posted to one event loop from other threads, run by one wake-up of it."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = weakref.ref(loop)
        """The loop (weakly: ``loop_calls`` keeps one per loop for as long as the loop lives)."""
        self._calls: list[tuple[Callable[..., Any], tuple[Any, ...]]] = []
        self._lock = threading.Lock()
        self._scheduled = False
        """Whether a wake-up of the loop is on its way (it runs every call queued by then)."""

    def post(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` in the loop's thread, after every call posted before it (from
        any thread); RuntimeError if the loop has closed."""
        loop = self._loop()
        if loop is None or loop.is_closed():
            raise RuntimeError("the event loop is closed")
        with self._lock:
            self._calls.append((fn, args))
            if self._scheduled:
                return
            pending: set[LoopCalls] | None = getattr(_held, "pending", None)
            if pending is not None:  # woken at the end of the thread's held block
                pending.add(self)
                return
            self._scheduled = True
        self._wake()

    def _wake(self) -> None:
        loop = self._loop()
        try:
            if loop is None:
                raise RuntimeError("the event loop is gone")
            loop.call_soon_threadsafe(self._run)
        except RuntimeError:  # the loop closed meanwhile: nothing will run these
            with self._lock:
                self._calls.clear()
                self._scheduled = False

    def _run(self) -> None:
        with self._lock:
            calls, self._calls = self._calls, []
            self._scheduled = False
        for fn, args in calls:
            try:
                fn(*args)
            except Exception:
                log.exception("a call posted to the event loop failed")

    def _release(self) -> None:
        """A held block has ended: wake the loop for its calls, unless a wake-up is pending."""
        with self._lock:
            if self._scheduled or not self._calls:
                return
            self._scheduled = True
        self._wake()


def loop_calls(loop: asyncio.AbstractEventLoop) -> LoopCalls:
    """The one ``LoopCalls`` of ``loop``."""
    with _every_lock:
        calls = _every.get(loop)
        if calls is None:
            calls = _every[loop] = LoopCalls(loop)
        return calls


@contextmanager
def held() -> Iterator[None]:
    """Hold the calls this thread posts in the block: each loop it posted to is woken once,
    when the block ends (a nested block is part of the outer one)."""
    if getattr(_held, "pending", None) is not None:
        yield
        return
    _held.pending = set()
    try:
        yield
    finally:
        pending, _held.pending = _held.pending, None
        for calls in pending:
            calls._release()
