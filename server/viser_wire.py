"""viser 1.1's server → tab wire format: a scene node's update written straight into a tab's
websocket, and the scene nodes a message from viser adds or removes.

viser sends a tab its messages in windows, one websocket message a window (its
``infra._infra._message_producer``): 8 bytes (little-endian) giving the size of a msgpack
document, 8 giving the size of that document compressed with zstd, the compressed document
(``{"messages": [...], "timestampSec": t, "binaryBufferLengths": [...]}``), then the arrays it
names, each 8-byte aligned. ``NodeUpdates`` writes one ``SceneNodeUpdateMessage`` in that
form with viser's own message class and serialiser, so that a live trial's frames reach a tab
without viser's per-message bookkeeping, its event loop and a second websocket hop (issue 25:
that path was a third of a worker's time); ``node_changes`` reads, from a window viser sent,
which nodes it adds and removes, so that the relay never sends a tab an update for a node the
tab does not have (``server.relay``). ``pyproject.toml`` pins viser to 1.1.x for this format.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec.msgpack
import numpy as np
import zstandard
from viser import _messages as viser_messages
from viser.infra._infra import _append_aligned_buffers

__all__ = ["ADDS", "REMOVES", "NodeUpdates", "node_changes", "read_window"]

ADDS = viser_messages.BatchedMeshesMessage.__name__
"""The message that adds the node a frame moves (``server.scene.FieldView``'s discs)."""
REMOVES = viser_messages.RemoveSceneNodeMessage.__name__
"""The message that removes a node (``scene.reset`` sends one for every node)."""
_HEAD = 16
"""Bytes before the compressed document: its size and its compressed size."""


class NodeUpdates:
    """Writes the updates of one scene node's properties, the same properties (names, dtypes
    and shapes) each time, as websocket messages of viser's: built once with viser's own
    message class and serialiser, then only the arrays and the time change."""

    def __init__(self, name: str, owner: str, example: dict[str, np.ndarray]) -> None:
        """name: the node; owner: the scope it belongs to (a tab's own scene's is its viser
        client id, as a string: viser stamps every scene message with it); example: the
        properties, with arrays of the dtypes and shapes every update will have."""
        buffers: list[memoryview] = []
        message = viser_messages.SceneNodeUpdateMessage(name, dict(example), owner)
        self._document = message.as_serializable_dict(buffers)
        self._dtypes = {key: value.dtype for key, value in example.items()}
        self._shapes = {key: value.shape for key, value in example.items()}
        self._zstd = zstandard.ZstdCompressor(level=1)  # viser's level
        self._lock = threading.Lock()  # a compressor is not to be shared between threads

    def encode(self, updates: dict[str, np.ndarray]) -> bytes:
        """One websocket message that sets ``updates`` (the example's properties, with its
        dtypes and shapes), as viser itself would send it in a window of its own."""
        if updates.keys() != self._shapes.keys():
            raise ValueError(f"updates of {sorted(updates)}, not {sorted(self._shapes)}")
        arrays = [np.ascontiguousarray(updates[key], self._dtypes[key]) for key in self._shapes]
        for key, array in zip(self._shapes, arrays, strict=True):
            if array.shape != self._shapes[key]:
                raise ValueError(f"{key} of shape {array.shape}, not {self._shapes[key]}")
        buffers = [a.data for a in arrays]
        inner = msgspec.msgpack.encode({
            "messages": (self._document,),
            "timestampSec": time.perf_counter(),
            "binaryBufferLengths": tuple(b.nbytes for b in buffers),
        })
        with self._lock:
            compressed = self._zstd.compress(inner)
        parts: list[bytes | memoryview] = [len(inner).to_bytes(8, "little"),
                                           len(compressed).to_bytes(8, "little"), compressed]
        _append_aligned_buffers(parts, buffers, _HEAD + len(compressed))
        return b"".join(parts)


def _document(raw: bytes) -> tuple[dict[str, Any], int]:
    """A window's document, and where it ends in ``raw`` (bytes)."""
    size = int.from_bytes(raw[:8], "little")
    end = _HEAD + int.from_bytes(raw[8:_HEAD], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[_HEAD:end], max_output_size=size)
    return msgspec.msgpack.decode(inner), end


def read_window(raw: bytes) -> tuple[dict[str, Any], bytes]:
    """A window viser sent, read: its document (the messages, with their arrays as
    placeholders) and its arrays' bytes (from the first 8-byte boundary after the
    document, each array 8-byte aligned)."""
    document, end = _document(raw)
    return document, raw[-(-end // 8) * 8:]


def node_changes(raw: bytes) -> Iterator[tuple[str, str]]:
    """(``ADDS`` or ``REMOVES``, node name) for each such message in a window viser sent, in
    order. A message that is not a window of viser's (a text frame, too short) has none."""
    if not isinstance(raw, bytes) or len(raw) < _HEAD:
        return
    for message in _document(raw)[0].get("messages", ()):
        kind = message.get("type")
        if kind in (ADDS, REMOVES) and isinstance(message.get("name"), str):
            yield kind, message["name"]
