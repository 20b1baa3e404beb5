"""Scripted clients for the co-play benchmarks (``coplay.py``, ``load.py``): a participant on
the play websocket and a stand-in for a browser tab on the viser relay."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable

from websockets.sync.client import connect

from server.relay import VISER_SUBPROTOCOL

__all__ = ["participant", "tab"]

KEY_PATTERN = [("right",), ("right", "up"), ("up",), ("left", "up"), ("left",),
               ("left", "down"), ("down",), ("right", "down")]
"""The held keys of successive key phases: every direction, diagonals included."""


def participant(base: str, sid: str, key: str, stop: threading.Event, rate: float = 60.0,
                go: threading.Event | None = None,
                received: Callable[[int], None] = lambda n: None) -> int:
    """Seat 0 of a session: hello; start (once ``go`` is set, if given); then ``rate``
    messages/s until ``stop``: a quarter-second of held keys (changes only), a quarter-second
    of pointer steering on an ellipse, and so on, pings filling the gaps. ``received(n)`` is
    told the size of every message that comes back. Returns the messages sent."""
    url = base.replace("http://", "ws://") + f"/ws/play/{sid}?seat=0&key={key}"
    with connect(url, max_size=None, max_queue=None) as ws:
        ws.send(json.dumps({"type": "hello", "aspect": 16 / 9}))

        def reader() -> None:
            try:
                while True:
                    received(len(ws.recv()))
            except Exception:  # the socket closed
                return

        threading.Thread(target=reader, daemon=True).start()
        if go is not None:
            go.wait()
        ws.send(json.dumps({"type": "start"}))
        held: set[str] = set()
        t0 = time.perf_counter()
        n = 0
        while not stop.is_set():
            t = time.perf_counter() - t0
            phase = int(t / 0.25)
            stamp = time.time() * 1e3
            want = set(KEY_PATTERN[(phase // 2) % len(KEY_PATTERN)]) if phase % 2 == 0 else set()
            if want != held:
                for k in sorted(held - want):
                    ws.send(json.dumps({"type": "key", "key": k, "down": False, "t": stamp}))
                for k in sorted(want - held):
                    ws.send(json.dumps({"type": "key", "key": k, "down": True, "t": stamp}))
                held = want
            elif phase % 2:
                ws.send(json.dumps({"type": "pointer", "x": 0.3 * math.cos(t),
                                    "y": 0.2 * math.sin(t), "t": stamp}))
            else:
                ws.send(json.dumps({"type": "ping", "t": stamp}))
            n += 1
            time.sleep(max(0.0, t0 + n / rate - time.perf_counter()))
        return n


def tab(base: str, sid: str, token: str, stop: threading.Event,
        received: Callable[[int], None] = lambda n: None) -> None:
    """A stand-in for a browser tab watching a session through the viser relay: it reports a
    camera once (in viser 1.1's own wire format, so that viser takes it as a client), then
    only receives until ``stop``, telling ``received(n)`` each message's size."""
    import msgspec

    camera = msgspec.msgpack.encode({
        "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [0.0, 0.0, 7.7], "fov": 0.14, "near": 0.01, "far": 100.0,
        "image_height": 520, "image_width": 900, "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 1.0, 0.0]})
    url = base.replace("http://", "ws://") + f"/viser/{sid}/view?token={token}"
    with connect(url, subprotocols=[VISER_SUBPROTOCOL], max_size=None) as ws:
        ws.send(camera)
        while not stop.is_set():
            try:
                received(len(ws.recv(timeout=0.2)))
            except TimeoutError:
                continue
