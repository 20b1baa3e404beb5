"""Calls posted into an event loop from other threads: in order, many to one wake-up."""

from __future__ import annotations

import asyncio
import logging
import threading

import pytest

from server.loopcalls import held, loop_calls


class _Counting(asyncio.SelectorEventLoop):
    """A loop that counts its wake-ups from other threads."""

    wakes = 0

    def call_soon_threadsafe(self, *args, **kwargs):  # type: ignore[override]
        self.wakes += 1
        return super().call_soon_threadsafe(*args, **kwargs)


@pytest.fixture
def loop():
    """A counting loop running in a thread of its own."""
    loop = _Counting()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    yield loop
    loop.call_soon_threadsafe(loop.stop)
    thread.join(5)
    loop.close()


def _drained(loop: asyncio.AbstractEventLoop) -> None:
    """Wait until the loop has run everything posted so far (a call after them all)."""
    done = threading.Event()
    loop_calls(loop).post(done.set)
    assert done.wait(10), "the loop never ran the calls"


def test_a_threads_calls_run_in_the_loop_in_order(loop):
    ran: list[tuple[int, str]] = []
    calls = loop_calls(loop)
    assert loop_calls(loop) is calls
    for i in range(50):
        calls.post(lambda i: ran.append((i, threading.current_thread().name)), i)
    _drained(loop)
    assert [i for i, _ in ran] == list(range(50))
    assert {name for _, name in ran} != {threading.current_thread().name}


def test_calls_held_by_a_thread_wake_the_loop_once_at_the_end(loop):
    ran: list[int] = []
    calls = loop_calls(loop)
    before = loop.wakes
    with held():
        for i in range(20):
            calls.post(ran.append, i)
        with held():  # a nested block is part of the outer one
            calls.post(ran.append, 20)
        assert loop.wakes == before and ran == []
    _drained(loop)
    assert ran == list(range(21))
    assert loop.wakes - before <= 2  # the block's one, and perhaps _drained's own


def test_a_call_that_raises_is_logged_and_the_others_still_run(loop, caplog):
    ran: list[int] = []
    calls = loop_calls(loop)

    def fail() -> None:
        raise ValueError("boom")

    with caplog.at_level(logging.ERROR, "herding.server"), held():
        calls.post(ran.append, 1)
        calls.post(fail)
        calls.post(ran.append, 2)
    _drained(loop)
    assert ran == [1, 2]
    assert any("posted to the event loop failed" in r.message for r in caplog.records)


def test_a_closed_loop_takes_no_calls():
    loop = asyncio.new_event_loop()
    calls = loop_calls(loop)
    loop.close()
    with pytest.raises(RuntimeError, match="closed"):
        calls.post(print)


def test_a_loop_that_is_gone_is_not_kept_alive_by_its_calls():
    import gc
    import weakref

    loop = asyncio.new_event_loop()
    loop_calls(loop).post(print)
    gone = weakref.ref(loop)
    loop.close()
    del loop
    gc.collect()
    assert gone() is None
