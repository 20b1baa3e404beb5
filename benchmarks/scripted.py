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
    """Seat 0 of a session, sending what the play page sends (``web/play.js``): hello; start
    (once ``go`` is set, if given); then until ``stop``, a quarter-second of held keys (a
    message at each change only, as a page sends no key repeats), a quarter-second of pointer
    steering on an ellipse at ``rate`` messages/s (a page sends a pressed pointer's moves at
    most every 8 ms), and so on; and a ping once a second, as the page pings. ``received(n)``
    is told the size of every message that comes back. Returns the messages sent."""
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
        sent = pinged = slot = 0
        while not stop.is_set():
            t = time.perf_counter() - t0
            phase = int(t / 0.25)
            stamp = time.time() * 1e3
            want = set(KEY_PATTERN[(phase // 2) % len(KEY_PATTERN)]) if phase % 2 == 0 else set()
            messages: list[dict[str, object]] = []
            if want != held:
                messages += [{"type": "key", "key": k, "down": False, "t": stamp}
                             for k in sorted(held - want)]
                messages += [{"type": "key", "key": k, "down": True, "t": stamp}
                             for k in sorted(want - held)]
                held = want
            elif phase % 2:
                messages.append({"type": "pointer", "x": 0.3 * math.cos(t),
                                 "y": 0.2 * math.sin(t), "t": stamp})
            if t >= pinged:
                messages.append({"type": "ping", "t": stamp})
                pinged += 1
            for m in messages:
                ws.send(json.dumps(m))
            sent += len(messages)
            slot += 1
            time.sleep(max(0.0, t0 + slot / rate - time.perf_counter()))
        return sent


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
