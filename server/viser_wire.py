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
A frame's document goes as a stored zstd frame (``stored_zstd``: a raw block, which every zstd
decoder reads, viser's wasm one in the tab included), written in advance but for its
timestamp: a frame costs about 4 µs to write instead of 22 µs with zstd and numpy.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator, Sequence
from typing import Any

import msgspec.msgpack
import numpy as np
import zstandard
from viser import _messages as viser_messages

__all__ = ["ADDS", "REMOVES", "NodeUpdates", "node_changes", "read_window", "stored_zstd"]

ADDS = viser_messages.BatchedMeshesMessage.__name__
"""The message that adds the node a frame moves (``server.scene.FieldView``'s discs)."""
REMOVES = viser_messages.RemoveSceneNodeMessage.__name__
"""The message that removes a node (``scene.reset`` sends one for every node)."""
_HEAD = 16
"""Bytes before the compressed document: its size and its compressed size."""


def stored_zstd(data: bytes) -> bytes:
    """A zstd frame (RFC 8878) that holds ``data`` uncompressed, in one raw block: what any
    zstd decoder reads as ``data``, written in no time. A frame's document is a few hundred
    bytes that zstd shrinks by a third while it costs more than the rest of the frame."""
    if len(data) > _RAW_BLOCK_MAX:
        raise ValueError(f"{len(data)} bytes: a raw block holds at most {_RAW_BLOCK_MAX}")
    # magic; descriptor: a 4-byte content size, single segment (the window is the content);
    # the content size; the block header: last block, raw, its size
    return (_ZSTD_MAGIC + b"\xa0" + len(data).to_bytes(4, "little")
            + ((len(data) << 3) | 1).to_bytes(3, "little") + data)


_ZSTD_MAGIC = (0xFD2FB528).to_bytes(4, "little")
_RAW_BLOCK_MAX = 128 << 10
"""The largest block of a zstd frame, bytes."""
_STAMP = 1.2345678901234567e300
"""A timestamp no clock gives: where the time goes in a document written in advance."""
_PACK_TIME = struct.Struct(">d").pack
"""A timestamp as msgpack writes a float64 after its 0xcb tag."""


class NodeUpdates:
    """Writes the updates of one scene node's properties, the same properties (names, dtypes
    and shapes) each time, as websocket messages of viser's: the document built once with
    viser's own message class and serialiser, then only the arrays and the time change (the
    document is sent as a stored zstd frame, ``stored_zstd``)."""

    def __init__(self, name: str, owner: str, example: dict[str, np.ndarray]) -> None:
        """name: the node; owner: the scope it belongs to (a tab's own scene's is its viser
        client id, as a string: viser stamps every scene message with it); example: the
        properties, with arrays of the dtypes and shapes every update will have."""
        buffers: list[memoryview] = []
        message = viser_messages.SceneNodeUpdateMessage(name, dict(example), owner)
        document = message.as_serializable_dict(buffers)
        self._dtypes = {key: value.dtype for key, value in example.items()}
        self._shapes = {key: value.shape for key, value in example.items()}
        self._sizes = tuple(value.nbytes for value in example.values())
        inner = msgspec.msgpack.encode({"messages": (document,), "timestampSec": _STAMP,
                                        "binaryBufferLengths": self._sizes})
        at = inner.index(b"\xcb" + _PACK_TIME(_STAMP)) + 1
        stored = stored_zstd(inner)
        self._before = (len(inner).to_bytes(8, "little") + len(stored).to_bytes(8, "little")
                        + stored[:len(stored) - len(inner) + at])
        """Everything up to the document's timestamp."""
        self._after = inner[at + 8:]
        """The document after its timestamp."""
        self._pads: list[bytes] = []
        """The padding before each array (each starts on an 8-byte boundary)."""
        offset = _HEAD + len(stored)
        for size in self._sizes:
            self._pads.append(bytes(-offset % 8))
            offset += -offset % 8 + size

    def encode(self, updates: dict[str, np.ndarray]) -> bytes:
        """One websocket message that sets ``updates`` (the example's properties, with its
        dtypes and shapes), as viser itself would send it in a window of its own."""
        if updates.keys() != self._shapes.keys():
            raise ValueError(f"updates of {sorted(updates)}, not {sorted(self._shapes)}")
        arrays = [np.ascontiguousarray(updates[key], self._dtypes[key]) for key in self._shapes]
        for key, array in zip(self._shapes, arrays, strict=True):
            if array.shape != self._shapes[key]:
                raise ValueError(f"{key} of shape {array.shape}, not {self._shapes[key]}")
        return self.encode_buffers([a.tobytes() for a in arrays])

    def encode_buffers(self, buffers: Sequence[bytes]) -> bytes:
        """``encode`` of the properties given as their arrays' bytes (C order, the example's
        dtypes), in the example's order; ValueError for a size that is not the example's."""
        if tuple(len(b) for b in buffers) != self._sizes:
            raise ValueError(f"buffers of {[len(b) for b in buffers]} bytes, not "
                             f"{list(self._sizes)}")
        parts = [self._before, _PACK_TIME(time.perf_counter()), self._after]
        for pad, buffer in zip(self._pads, buffers, strict=True):
            parts += (pad, buffer)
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
