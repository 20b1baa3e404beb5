"""Publishing a cut-off recording fast: the frames its gzip stream holds, without re-encoding.

``herding.record.RecordingWriter`` writes ``*.jsonl.gz.partial`` as one gzip member and
flushes it (``Z_SYNC_FLUSH``) every few frames; each flush ends on a whole line, byte-aligned,
with the 4 bytes ``00 00 ff ff``. A file a crash cut off is therefore, up to its last flush, a
valid deflate stream that only lacks its last block and trailer. ``salvage_partial`` keeps
those bytes as they are, closes the member (an empty final block, then the CRC-32 and length of
what it holds), and appends a second gzip member holding the end line
``{"end": {"success": false, ..., "ended": "incomplete", "abort_reason": ...}, "frames": F}``.
A stream that was closed without an end line (as ``RecordingWriter.abandon`` leaves it) keeps
all of its deflate data; its trailer is written anew from what was read (the file's own may be
cut off, wholly or in part).
gzip readers read concatenated members as one stream, so the result reads as a normal
recording (``herding.record.read_trial``). It costs one decompression of the file (no JSON
parsing, no compression): a 60,000-frame trial in a fraction of a second, where reading and
re-writing it (``read_partial_trial`` then ``write_trial``) takes seconds.

What it keeps is what ``read_partial_trial`` would read, less the frames after the last flush
(at most the writer's ``flush_every`` − 1). A file it cannot read this way (not gzip, no
flush point after a frame, or an end line already written) is read and re-written in full.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import os
import struct
import zlib
from pathlib import Path
from typing import Any

from herding.errors import InputError
from herding.record import FORMAT, FORMAT_VERSION, RecordingError, read_partial_trial, write_trial

__all__ = ["salvage_partial"]

_SYNC = b"\x00\x00\xff\xff"
"""The end of a Z_SYNC_FLUSH: an empty stored block's length and its complement."""
_LAST_BLOCK = b"\x01\x00\x00\xff\xff"
"""An empty final stored block: closes a byte-aligned deflate stream."""
_GZIP_HEADER = 10
"""Bytes of a gzip header without optional fields (flags 0), as ``gzip.GzipFile`` writes with
an empty file name."""
_FRAME = b'\n{"k":'
_END = b'\n{"end":'
_PROBED = 64
"""Flush points tried at the end of a file (one is every 5 frames, 0.1 s of a trial)."""
_PIECE = 1 << 20
"""Bytes of compressed data fed to the inflater at once before those."""


class _Cut:
    """The last flush point found: bytes of the file, and of the text, up to it."""

    def __init__(self) -> None:
        self.offset = 0
        """Bytes of the file up to the flush point (inclusive of its marker)."""
        self.size = 0
        """Bytes of text the stream holds up to there."""
        self.crc = 0
        """CRC-32 of that text."""
        self.frames = 0
        """Frame lines in that text."""


def _pieces(raw: bytes) -> list[tuple[int, bool]]:
    """Where to stop feeding the inflater: (end offset, whether it is a flush point to try).
    Only the last ``_PROBED`` flush points are tried; before them the data goes in pieces of
    at least ``_PIECE`` bytes (fewer calls)."""
    marks = []
    at = raw.find(_SYNC, _GZIP_HEADER)
    while at >= 0:
        marks.append(at + len(_SYNC))
        at = raw.find(_SYNC, at + 1)
    pieces: list[tuple[int, bool]] = []
    last = _GZIP_HEADER
    for i, end in enumerate(marks):
        probe = i >= len(marks) - _PROBED
        if probe or end - last >= _PIECE:
            pieces.append((end, probe))
            last = end
    pieces.append((len(raw), False))
    return pieces


def _scan(raw: bytes) -> tuple[_Cut | None, bytes, bool, bool]:
    """(the last usable flush point or None, the header line, whether the stream ended
    (a finished member), whether an end line was seen). Data that does not inflate ends the
    scan: a crash leaves the last block half-written."""
    view = memoryview(raw)
    inflate = zlib.decompressobj(-zlib.MAX_WBITS)
    best: _Cut | None = None
    size = crc = frames = 0
    tail = b""  # the last bytes of text so far: a line start split between pieces is found
    head = b""
    end_seen = False
    start = _GZIP_HEADER
    for stop, probe in _pieces(raw):
        if stop <= start:
            continue
        try:
            text = inflate.decompress(view[start:stop])
        except zlib.error:
            break
        start = stop
        if b"\n" not in head:
            head += text
        frames += (tail[-(len(_FRAME) - 1):] + text[:len(_FRAME) - 1]).count(_FRAME) \
            + text.count(_FRAME)
        end_seen = end_seen or _END in tail + text[:len(_END)] or _END in text
        size += len(text)
        crc = zlib.crc32(text, crc)
        tail = (tail + text[-len(_END):])[-(len(_END) - 1):]
        if inflate.eof:  # a finished member: all of its deflate data is good
            best = _Cut()
            best.offset = len(raw) - len(inflate.unused_data)  # its trailer is written anew
            best.size, best.crc, best.frames = size, crc, frames
            break
        if not probe or not tail.endswith(b"\n"):
            continue
        trial = inflate.copy()
        if trial.decompress(_LAST_BLOCK) == b"" and trial.eof:
            best = _Cut()
            best.offset, best.size, best.crc, best.frames = stop, size, crc, frames
    return best, head.split(b"\n", 1)[0], inflate.eof, end_seen


def _end_line(frames: int, why: str, note: dict[str, Any] | None) -> bytes:
    end = {"success": False, "completion_time_s": None, "frames": frames,
           "ended": "incomplete", "abort_reason": f"the recording was cut off ({why})",
           **(note or {})}
    return (json.dumps({"end": end, "frames": frames}, separators=(",", ":")) + "\n").encode()


def _check_header(path: Path, line: bytes) -> None:
    try:
        header = json.loads(line)
    except ValueError as err:
        raise RecordingError(f"{path}, line 1: not a recording header: {err}") from None
    if not (isinstance(header, dict) and header.get("format") == FORMAT
            and header.get("version") == FORMAT_VERSION):
        raise RecordingError(f"{path}, line 1: not a {FORMAT} version {FORMAT_VERSION} header")


def salvage_partial(source: str | os.PathLike[str], dest: str | os.PathLike[str],
                    note: dict[str, Any] | None = None) -> int:
    """Write to ``dest`` (which must not exist; its name ends in ``.gz``) the recording that
    the cut-off ``source`` holds, marked ``"ended": "incomplete"``, and fsync it; returns its
    frames. ``note``: more fields for its end line (e.g. a better ``abort_reason``; not
    ``success``, ``completion_time_s``, ``frames`` or ``ended``). ``source`` is only read.
    RecordingError if it holds no header or no complete frame; OSError from the file system
    (``dest`` is then removed)."""
    source, dest = Path(source), Path(dest)
    if note and {"success", "completion_time_s", "frames", "ended"} & set(note):
        raise InputError(f"a note cannot change what the recording says: {sorted(note)}")
    raw = source.read_bytes()
    cut, header, finished, end_seen = None, b"", False, False
    if raw[:4] == b"\x1f\x8b\x08\x00":
        cut, header, finished, end_seen = _scan(raw)
    if cut is None or end_seen or cut.frames == 0:
        # not as the writer leaves a crash: read it all and write it anew
        trial = read_partial_trial(source)
        write_trial(dest, dataclasses.replace(trial, outcome={**trial.outcome, **(note or {})}))
        return trial.frames
    _check_header(source, header)
    why = "it ends without its end line" if finished else "the file ends mid-stream"
    try:
        with open(dest, "xb") as out:
            out.write(memoryview(raw)[:cut.offset])
            if not finished:
                out.write(_LAST_BLOCK)
            # the member's trailer: that of a closed stream (as abandon() leaves it) may be
            # cut off too, so it is always written from what was read
            out.write(struct.pack("<II", cut.crc, cut.size & 0xFFFFFFFF))
            out.write(gzip.compress(_end_line(cut.frames, why, note), compresslevel=1,
                                    mtime=0))
            out.flush()
            os.fsync(out.fileno())
    except BaseException:
        dest.unlink(missing_ok=True)
        raise
    return cut.frames
