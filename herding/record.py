"""Trial recordings: one trial's frames, who drove it and how it ended, and its file format.

A ``Trial`` holds one trial as arrays; the same type serves simulated trials (evaluation), the
lab's human trials (``herding.humans``) and browser co-play sessions (``server``).

File format, version 1: UTF-8 JSON Lines, gzip-compressed when the file name ends in ``.gz``
(or has ``.gz`` before a last suffix, as ``x.jsonl.gz.partial`` has while it is written).

- line 1: the header ``{"format": "herding-trial", "version": 1, "config": {...} | null,
  "seed": int | null, "drivers": [{...}, {...}], "meta": {...}}``;
- lines 2 .. F + 1, one per frame k = 0 .. F − 1: ``{"k": k, "t": time_s, "h": [[x, y], [x, y]],
  "ta": [[x, y], ...]}``, plus ``"hv"`` and ``"tv"`` (herder and target velocities) in every
  frame or in none, and, for live trials, ``"c"`` (the commands (2, 2), m/s, that produced this
  frame; zero at frame 0) and ``"ts"`` (``[scheduled, actual]``, s on the trial's clock, of the
  tick that produced it; ``[0, 0]`` at frame 0, the clock's origin) in every frame or in none;
- interleaved with the frames, live trials' input events: ``{"in": {"kind": ..., ..., "k": k,
  "herder": h}}``, each written before the frame its tick produced (event k was applied by the
  tick that turned frame k into frame k + 1). The kinds and their fields (``herding.inputs``):
  "key" (key, down), "pointer" (x, y, m or both null), "gamepad" (x, y, −1..1), "release",
  each with optional "t_page" (the page's clock, ms) and "arrive_s" (arrival on the trial's
  clock, s); and "state" (keys, pointer, stick, device: the held input at the start). They are
  declared, made and checked by ``herding.inputs`` (every read checks their shape);
- interleaved likewise, optional (live trials since the pings): the page's measured round
  trips, ``{"rtt": {"k": k, "person": p, "ms": ms}}`` (person p's round trip to the server,
  ms, measured on the server's clock and written before frame k + 1, ``RTT_FIELDS``); a trial
  with any ends with their summary in its end line (``rtt_summary``: ``rtt_median_ms``,
  ``rtt_p95_ms``, ``rtt_pings``);
- last line: ``{"end": {"success": bool, "completion_time_s": float | null, "frames": F, ...},
  "frames": F}``.

Positions are in m and velocities in m/s, world frame (x along the field's long axis, y along
its short axis, origin at the field centre); times in s. Floats are written with Python's
shortest round-trip repr, so a trial written and read back is bit-for-bit equal. ``drivers``,
``meta`` and ``outcome`` must hold JSON-native values (dicts with string keys, lists, strings,
finite numbers, booleans, None) to round-trip equal.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import zlib
from collections.abc import Generator
from contextlib import closing, suppress
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple, NoReturn, cast

import msgspec
import numpy as np

from herding.config import ConfigError, TaskConfig
from herding.errors import InputError
from herding.files import fsync_folder
from herding.inputs import check_record
from herding.outcome import Outcome, classify_outcome
from herding.rollout import Rollout

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_RTT_MS",
    "RTT_FIELDS",
    "RecordingError",
    "RecordingWriter",
    "Trial",
    "read_partial_trial",
    "read_trial",
    "rtt_summary",
    "trial_from_rollout",
    "write_trial",
]

FORMAT = "herding-trial"
"""The header's "format" value."""
FORMAT_VERSION = 1
"""The version this module writes and the only one it reads."""

COMPRESS_LEVEL = 1
"""gzip level of recordings: 1 compresses a frame line in about 6 µs where the default 9
takes about 70 µs, for files about 10 % larger (live trials write 50 lines a second)."""
_HEADER_KEYS = ("format", "version", "config", "seed", "drivers", "meta")
_FRAME_KEYS = frozenset({"k", "t", "h", "ta"})
_VELOCITY_KEYS = frozenset({"hv", "tv"})
_LIVE_KEYS = frozenset({"c", "ts"})
_ARRAY_FIELDS = (
    "time_s", "herder_pos", "target_pos", "herder_vel", "target_vel", "commands", "tick_s"
)


class RecordingError(InputError):
    """A recording file is unreadable or invalid; the message names the file, line and fault."""


# ---------------------------------------------------------------------------- validation
def _is_number(value: Any) -> bool:
    """True for a JSON number (int or float, not bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _finite(value: float) -> bool:
    """True for a finite number (an int too large for a float counts as non-finite)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _check_header_fields(
    config: TaskConfig | None, seed: int | None, drivers: Any, meta: Any
) -> None:
    """Raise ValueError unless config, seed, drivers and meta are of the recorded kinds."""
    if config is not None and not isinstance(config, TaskConfig):
        raise InputError(f"config must be a TaskConfig or None, got {type(config).__name__}")
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
        raise InputError(f"seed must be a non-negative integer or None, got {seed!r}")
    if not (isinstance(drivers, list) and len(drivers) == 2
            and all(isinstance(d, dict) for d in drivers)):
        raise InputError(f"drivers must be a list of 2 dicts (one per herder), got {drivers!r}")
    if not isinstance(meta, dict):
        raise InputError(f"meta must be a dict, got {type(meta).__name__}")


def _check_outcome(outcome: Any, frames: int) -> None:
    """Raise ValueError unless outcome has a bool success, a completion time and F frames,
    and, where it says how the trial ended, a valid ``herding.outcome.Outcome``."""
    if not isinstance(outcome, dict):
        raise InputError(f"outcome must be a dict, got {type(outcome).__name__}")
    missing = [k for k in ("success", "completion_time_s", "frames") if k not in outcome]
    if missing:
        raise InputError(f"outcome lacks {', '.join(missing)}")
    if not isinstance(outcome["success"], bool):
        raise InputError(f"outcome success must be true or false, got {outcome['success']!r}")
    done = outcome["completion_time_s"]
    if done is not None and not (_is_number(done) and _finite(done) and done >= 0):
        raise InputError(f"outcome completion_time_s must be a time >= 0 s or None, got {done!r}")
    if "ended" in outcome:  # our own trials; the lab's human trials only say success
        Outcome.from_dict(outcome)
    if outcome["frames"] != frames or isinstance(outcome["frames"], bool):
        raise InputError(f"outcome frames={outcome['frames']!r} but the trial has {frames} frames")


MAX_RTT_MS = 60_000.0
"""The largest round trip a recording holds, ms (a longer one is no measure of a link)."""
RTT_FIELDS = ("k", "person", "ms")
"""The fields of a recorded round trip, in order."""


def _check_rtts(rtts: Any, frames: int) -> None:
    """Raise ValueError unless rtts is a list of round trips (``RTT_FIELDS``: "k" a frame
    0 .. F − 1 in order, "person" 0 or 1, "ms" a time in 0 .. ``MAX_RTT_MS``)."""
    if not isinstance(rtts, list):
        raise InputError(f"rtt must be a list, got {type(rtts).__name__}")
    last = 0
    for rtt in rtts:
        if not isinstance(rtt, dict) or tuple(rtt) != RTT_FIELDS:
            raise InputError(f"round trip {rtt!r}: must hold exactly {', '.join(RTT_FIELDS)}")
        k, person, ms = rtt["k"], rtt["person"], rtt["ms"]
        if not isinstance(k, int) or isinstance(k, bool) or not last <= k < frames:
            raise InputError(f"round trip {rtt!r}: 'k' must be a frame in order, "
                             f"{last} .. {frames - 1}")
        if person not in (0, 1) or isinstance(person, bool):
            raise InputError(f"round trip {rtt!r}: 'person' must be 0 or 1")
        if not (_is_number(ms) and _finite(ms) and 0 <= ms <= MAX_RTT_MS):
            raise InputError(f"round trip {rtt!r}: 'ms' must be a time in 0 .. "
                             f"{MAX_RTT_MS:g} ms")
        last = k


def rtt_summary(rtts: list[dict[str, Any]]) -> dict[str, Any]:
    """The end line's summary of a trial's round trips: ``rtt_median_ms`` and
    ``rtt_p95_ms`` (ms, 0.1 ms apart) of the person whose link was slowest (the larger median,
    and the larger p95, of each person's own), and ``rtt_pings`` (how many in all); {} for
    none."""
    if not rtts:
        return {}
    people = {r["person"] for r in rtts}
    each = [np.array([r["ms"] for r in rtts if r["person"] == p], dtype=float) for p in people]
    return {"rtt_median_ms": round(max(float(np.median(a)) for a in each), 1),
            "rtt_p95_ms": round(max(float(np.percentile(a, 95)) for a in each), 1),
            "rtt_pings": len(rtts)}


def _check_inputs(inputs: Any, frames: int) -> None:
    """Raise ValueError unless inputs is a list of valid events (``_check_event``) whose "k"
    are frames 0 .. F − 1 in order."""
    if not isinstance(inputs, list):
        raise InputError(f"inputs must be a list, got {type(inputs).__name__}")
    last = 0
    for event in inputs:
        check_record(event)
        k = event.get("k")
        if not isinstance(k, int) or isinstance(k, bool) or not last <= k < frames:
            raise InputError(f"input event {event!r}: 'k' must be a frame in order, "
                             f"{last} .. {frames - 1}")
        last = k


def _array(value: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a read-only float64 copy of ``shape`` (None: any size), all finite."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} is not a numeric array") from None
    if arr.ndim != len(shape) or any(
        n is not None and n != m for n, m in zip(shape, arr.shape, strict=True)
    ):
        want = " × ".join("·" if n is None else str(n) for n in shape)
        raise InputError(f"{name} has shape {arr.shape}, expected ({want})")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} holds NaN or infinite values")
    arr.setflags(write=False)
    return arr


def _listed(value: Any, name: str, shape: tuple[int | None, ...]) -> Any:
    """``value`` as nested lists of floats for a line, checked as ``_array`` checks it; a
    float64 array of ``shape`` or a tuple of floats of its length goes without a copy, its
    finiteness left to the line's ``_dumps`` (``RecordingWriter.append`` names the field)."""
    if isinstance(value, np.ndarray):
        if value.dtype == np.float64 and (value.shape == shape or (
                value.ndim == len(shape) and all(
                    n is None or n == m for n, m in zip(shape, value.shape, strict=True)))):
            return value.tolist()
    elif (isinstance(value, tuple) and len(shape) == 1 and len(value) == shape[0]
          and all(type(v) is float for v in value)):
        return list(value)
    return _array(value, name, shape).tolist()


# ---------------------------------------------------------------------------- the trial
@dataclass(frozen=True, eq=False, kw_only=True)
class Trial:
    """One recorded trial. F frames, T targets; arrays are read-only float64 copies.

    config: the task (None only for foreign data whose layout maps to no TaskConfig).
    seed: the trial seed of a simulated trial, None for human data.
    drivers: one dict per herder (0 = bottom, 1 = top), e.g. {"name": "dpmp", "params": {...}}
    or {"name": "human", "type": "human_expert"}.
    time_s: (F,) strictly increasing times, s (0 at the first frame for new recordings).
    herder_pos: (F, 2, 2) and target_pos: (F, T, 2) positions, m, world frame.
    herder_vel: (F, 2, 2) and target_vel: (F, T, 2) velocities, m/s, or None (not recorded).
    commands: (F, 2, 2) the commanded herder velocities that produced each frame, m/s (zero at
    frame 0), or None. tick_s: (F, 2) [scheduled, actual] time of the tick that produced each
    frame, s on the trial's clock ([0, 0] at frame 0), or None. Both come from live trials.
    inputs: the human input events, each a JSON-native dict of the shape the module docstring
    gives, with "k" (the frame whose tick applied it, 0 .. F − 1), "herder" and "kind"; in the
    order they were applied.
    rtt: the people's round trips to the server (``RTT_FIELDS``), in the order measured; [] for
    trials recorded without them.
    outcome: at least "success" (bool), "completion_time_s" (s, or None) and "frames" (F).
    meta: free-form JSON-native details (source, creation time, ...).

    Two trials are equal when every field is, the arrays bit for bit.
    """

    config: TaskConfig | None
    seed: int | None
    drivers: list[dict[str, Any]]
    time_s: np.ndarray
    herder_pos: np.ndarray
    target_pos: np.ndarray
    herder_vel: np.ndarray | None = None
    target_vel: np.ndarray | None = None
    commands: np.ndarray | None = None
    tick_s: np.ndarray | None = None
    inputs: list[dict[str, Any]] = field(default_factory=list)
    rtt: list[dict[str, Any]] = field(default_factory=list)
    outcome: dict[str, Any]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Validate every field; store the arrays as read-only float64 copies."""
        _check_header_fields(self.config, self.seed, self.drivers, self.meta)
        time_s = _array(self.time_s, "time_s", (None,))
        f = time_s.shape[0]
        if f < 1:
            raise InputError("a trial needs at least one frame")
        if np.any(np.diff(time_s) <= 0):
            raise InputError("time_s must be strictly increasing")
        t = None if self.config is None else self.config.n_targets
        target_pos = _array(self.target_pos, "target_pos", (f, t, 2))
        t = target_pos.shape[1]
        if t < 1:
            raise InputError("a trial needs at least one target")
        arrays = {
            "time_s": time_s,
            "herder_pos": _array(self.herder_pos, "herder_pos", (f, 2, 2)),
            "target_pos": target_pos,
        }
        if (self.herder_vel is None) != (self.target_vel is None):
            raise InputError("give both herder_vel and target_vel or neither")
        if self.herder_vel is not None:
            arrays["herder_vel"] = _array(self.herder_vel, "herder_vel", (f, 2, 2))
        if self.target_vel is not None:
            arrays["target_vel"] = _array(self.target_vel, "target_vel", (f, t, 2))
        if (self.commands is None) != (self.tick_s is None):
            raise InputError("give both commands and tick_s or neither")
        if self.commands is not None:
            arrays["commands"] = _array(self.commands, "commands", (f, 2, 2))
            arrays["tick_s"] = _array(self.tick_s, "tick_s", (f, 2))
        _check_inputs(self.inputs, f)
        _check_rtts(self.rtt, f)
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)
        _check_outcome(self.outcome, f)

    @property
    def frames(self) -> int:
        """Number of frames F."""
        return int(self.time_s.shape[0])

    @property
    def n_targets(self) -> int:
        """Number of targets T."""
        return int(self.target_pos.shape[1])

    def __eq__(self, other: object) -> bool:
        """Every field equal, the arrays bit for bit."""
        if not isinstance(other, Trial):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if f.name in _ARRAY_FIELDS:
                if (a is None) != (b is None):
                    return False
                if a is not None and (a.shape != b.shape or a.tobytes() != b.tobytes()):
                    return False
            elif a != b:
                return False
        return True


def trial_from_rollout(
    rollout: Rollout,
    index: int,
    drivers: list[dict[str, Any]],
    meta: dict[str, Any] | None = None,
) -> Trial:
    """World ``index`` of a recorded rollout as a Trial: frames 0 .. its length, time k·dt s.

    The outcome is ``herding.outcome.classify_outcome`` of ``rollout.final``, with the frame
    count; a world still running when the rollout stopped (``max_frames``) is "aborted".
    """
    if rollout.herder_pos is None or rollout.target_pos is None:
        raise InputError("the rollout holds no frames (it was run with record=False)")
    if not 0 <= index < rollout.final.batch:
        raise IndexError(f"world {index} is out of range for a batch of {rollout.final.batch}")
    dt = rollout.config.dt
    n = int(rollout.length[index]) + 1
    cut = None if rollout.final.done[index] else f"the run stopped at frame {n - 1}"
    outcome = classify_outcome(rollout.final, rollout.config, cut, index)
    return Trial(
        config=rollout.config,
        seed=int(rollout.final.seed[index]),
        drivers=drivers,
        time_s=np.arange(n) * dt,
        herder_pos=rollout.herder_pos[:n, index],
        target_pos=rollout.target_pos[:n, index],
        herder_vel=None if rollout.herder_vel is None else rollout.herder_vel[:n, index],
        target_vel=None if rollout.target_vel is None else rollout.target_vel[:n, index],
        outcome={**outcome.to_dict(), "frames": n},
        meta={} if meta is None else meta,
    )


# ---------------------------------------------------------------------------- writing
_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))
"""One encoder for every line (``json.dumps`` with options builds a new one per call)."""


def _numpy_scalar(obj: Any) -> Any:
    """A numpy scalar as the Python number it holds (``json`` writes a ``np.float64``, a
    subclass of float, as a float; msgspec asks); TypeError for anything else."""
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"Encoding objects of type {type(obj).__name__} is unsupported")


_LIVE_ENCODER = msgspec.json.Encoder(enc_hook=_numpy_scalar)
"""A live trial's frame and input lines: the same JSON (compact, keys in order) that
``_dumps`` writes, its numbers the same floats in the shortest form that reads back as them,
which for some is spelled otherwise (``1e-05`` is ``0.00001``): 20× faster than ``json`` on
these machines (a live frame 100 → 5 µs), where every live trial writes 50 lines a second.
It writes NaN and infinity as null, which ``append`` refuses; an input line's numbers are
checked finite first (``herding.inputs.check_record``)."""


def _dumps(obj: Any) -> str:
    """One compact JSON line; NaN and infinity are refused (ValueError)."""
    return _ENCODER.encode(obj)


class RecordingWriter:
    """Stream a trial to ``path`` frame by frame (see the module docstring for the format).

    Frames go to ``path + ".partial"`` (gzip-compressed like the final file), flushed after every
    ``flush_every`` frames, so a crash loses at most the frames since the last flush.
    ``close(outcome)`` adds the end line, fsyncs and renames the partial file to ``path``
    atomically. As a context manager:
    if the block raises, or ends without ``close``, the partial file is left for recovery and
    no final file is created. An existing partial file is never overwritten (FileExistsError).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        config: TaskConfig | None,
        seed: int | None,
        drivers: list[dict[str, Any]],
        meta: dict[str, Any],
        flush_every: int = 1,
    ) -> None:
        """flush_every: frames between flushes to the file (1: every frame). A crash loses
        at most the frames since the last flush."""
        _check_header_fields(config, seed, drivers, meta)
        if not isinstance(flush_every, int) or flush_every < 1:
            raise InputError(f"flush_every must be an integer >= 1, got {flush_every!r}")
        self.flush_every = flush_every
        header = _dumps({
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "config": None if config is None else config.to_dict(),
            "seed": seed,
            "drivers": drivers,
            "meta": meta,
        })
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        self.frames = 0
        """Frames appended so far."""
        self._n_targets = None if config is None else config.n_targets
        self._velocities: bool | None = None
        self._live: bool | None = None
        self._last_k = 0
        self._rtts: list[dict[str, Any]] = []
        self._last_t = -math.inf
        self._open = True
        self._pending: list[bytes] = []
        """Lines written since the last flush, not yet handed to the stream."""
        self._raw = open(self.partial_path, "xb")  # closed by close() or __exit__
        self._stream: Any = self._raw
        if self.path.name.endswith(".gz"):
            self._stream = gzip.GzipFile(filename="", mode="wb", fileobj=self._raw, mtime=0,
                                         compresslevel=COMPRESS_LEVEL)
        self._write(header)

    def _write(self, line: str, flush: bool = True) -> None:
        self._write_raw(line.encode("utf-8"), flush)

    def _write_raw(self, line: bytes, flush: bool = True) -> None:
        """Queue ``line``; at a flush, write every queued line to the stream in one call
        and flush it (one compression call per flush, not per line: the lines between two
        flushes were never on disk before it either)."""
        self._pending.append(line)
        if flush:
            self._pending.append(b"")
            lines, self._pending = b"\n".join(self._pending), []  # lost if the write fails
            self._stream.write(lines)
            self._stream.flush()

    def append(
        self,
        time_s: float,
        herder_pos: np.ndarray,
        target_pos: np.ndarray,
        herder_vel: np.ndarray | None = None,
        target_vel: np.ndarray | None = None,
        command: np.ndarray | None = None,
        tick: tuple[float, float] | None = None,
    ) -> None:
        """Write the next frame: time (s), positions (2, 2) and (T, 2) in m, velocities in m/s,
        and for live trials the command (2, 2), m/s, and the tick's [scheduled, actual] time, s.

        The first frame fixes T and which optional parts are recorded; later frames must match.
        """
        if not self._open:
            raise RuntimeError(f"{self.path}: the writer is closed")
        t = float(time_s)
        if not math.isfinite(t) or t <= self._last_t:
            raise InputError(f"time_s={t!r} must be finite and after the last frame's")
        vel = herder_vel is not None
        if vel != (target_vel is not None):
            raise InputError("give both herder_vel and target_vel or neither")
        if self._velocities is not None and vel != self._velocities:
            raise InputError("velocities must be recorded in every frame or in none")
        live = command is not None
        if live != (tick is not None):
            raise InputError("give both command and tick or neither")
        if self._live is not None and live != self._live:
            raise InputError("commands and ticks must be recorded in every frame or in none")
        parts: list[tuple[str, Any, str, tuple[int | None, ...]]] = [
            ("h", herder_pos, "herder_pos", (2, 2)),
            ("ta", target_pos, "target_pos", (self._n_targets, 2))]
        line: dict[str, Any] = {"k": self.frames, "t": t}
        for key, value, name, shape in parts:
            line[key] = _listed(value, name, shape)
        n_targets = len(line["ta"])
        if vel:
            parts += [("hv", herder_vel, "herder_vel", (2, 2)),
                      ("tv", target_vel, "target_vel", (n_targets, 2))]
        if live:
            parts += [("c", command, "command", (2, 2)), ("ts", tick, "tick", (2,))]
        for key, value, name, shape in parts[2:]:
            line[key] = _listed(value, name, shape)
        raw = _LIVE_ENCODER.encode(line)
        if b"null" in raw:  # a NaN or an infinity (the encoder writes null): say where
            for _, value, name, shape in parts:
                _array(value, name, shape)
            raise InputError(f"frame {self.frames} holds a value that is not a finite number")
        self._write_raw(raw, flush=(self.frames + 1) % self.flush_every == 0)
        self._n_targets = n_targets
        self._velocities = vel
        self._live = live
        self._last_t = t
        self.frames += 1

    def add_input(self, event: dict[str, Any]) -> None:
        """Write one applied input event; its "k" must be the last frame written (its tick
        turns that frame into the next) and not before an earlier event's."""
        if not self._open:
            raise RuntimeError(f"{self.path}: the writer is closed")
        k = event.get("k")
        if self.frames == 0 or k != self.frames - 1 or k < self._last_k:
            raise InputError(f"input event {event!r}: 'k' must be the last frame written "
                             f"({self.frames - 1})")
        _check_inputs([event], self.frames)
        # every number of a checked event is finite: msgspec's JSON, as a frame's line
        self._write_raw(_LIVE_ENCODER.encode({"in": event}), flush=False)  # with its frame
        self._last_k = k

    def add_rtt(self, k: int, person: int, ms: float) -> None:
        """Write one round trip of ``person``'s page to the server, ``ms``; ``k`` must be the
        last frame written, as an input's (``add_input``)."""
        if not self._open:
            raise RuntimeError(f"{self.path}: the writer is closed")
        rtt = {"k": k, "person": person, "ms": ms}
        if self.frames == 0 or k != self.frames - 1:
            raise InputError(f"round trip {rtt!r}: 'k' must be the last frame written "
                             f"({self.frames - 1})")
        _check_rtts([*self._rtts[-1:], rtt], self.frames)
        self._write(_dumps({"rtt": rtt}), flush=False)
        self._rtts.append(rtt)

    def _release(self) -> None:
        """Finish the stream, flush and fsync it and close the partial file."""
        self._open = False
        if self._pending:
            self._pending.append(b"")
            lines, self._pending = b"\n".join(self._pending), []
            self._stream.write(lines)
        if self._stream is not self._raw:
            self._stream.close()
        self._raw.flush()
        os.fsync(self._raw.fileno())
        self._raw.close()

    def close(self, outcome: dict[str, Any]) -> Path:
        """Write the end line and publish the file atomically; returns its path.

        outcome: "success" (bool) and "completion_time_s" (s, or None); "frames" is filled in
        from the frames appended (if given, it must match).
        """
        if not self._open:
            raise RuntimeError(f"{self.path}: the writer is closed")
        if self.frames == 0:
            raise InputError(f"{self.path}: a trial needs at least one frame")
        end = {"frames": self.frames, **outcome, **rtt_summary(self._rtts)}
        _check_outcome(end, self.frames)
        self._write(_dumps({"end": end, "frames": self.frames}))
        self._release()
        os.replace(self.partial_path, self.path)
        fsync_folder(self.path.parent)
        return self.path

    def abandon(self) -> None:
        """Stop writing without an end line: close the file, keep the partial file (for
        ``read_partial_trial`` or the server's recovery). Never raises: on a full disk the
        bytes that could not be written are lost, and what was flushed stays."""
        if self._open:
            try:
                self._release()
            except OSError:
                with suppress(OSError):  # a close that flushes fails again
                    self._raw.close()

    def _discard(self) -> None:
        """Close and delete the partial file (for ``write_trial``'s failures)."""
        if self._open:
            self._release()
        self.partial_path.unlink(missing_ok=True)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if not self._open:
            return
        self._release()
        if exc_type is None:
            raise RuntimeError(
                f"{self.path}: the block ended without close(outcome); "
                f"{self.frames} frame(s) are kept in {self.partial_path}"
            )


def write_trial(path: str | os.PathLike[str], trial: Trial) -> Path:
    """Write ``trial`` to ``path`` atomically (gzip when the name ends in .gz); returns the path.

    On failure nothing is left behind: neither the final file nor a partial one.
    """
    writer = RecordingWriter(path, trial.config, trial.seed, trial.drivers, trial.meta)
    try:
        vel = trial.herder_vel is not None and trial.target_vel is not None
        live = trial.commands is not None and trial.tick_s is not None
        inputs = iter(trial.inputs)
        event = next(inputs, None)
        rtts = iter(trial.rtt)
        rtt = next(rtts, None)
        # indexed only where ``vel`` and ``live`` say they are there
        herder_vel = cast(np.ndarray, trial.herder_vel)
        target_vel = cast(np.ndarray, trial.target_vel)
        commands = cast(np.ndarray, trial.commands)
        tick_s = cast(np.ndarray, trial.tick_s)
        for k in range(trial.frames):
            writer.append(
                trial.time_s[k],
                trial.herder_pos[k],
                trial.target_pos[k],
                herder_vel[k] if vel else None,
                target_vel[k] if vel else None,
                commands[k] if live else None,
                tuple(tick_s[k]) if live else None,
            )
            while event is not None and event["k"] == k:
                writer.add_input(event)
                event = next(inputs, None)
            while rtt is not None and rtt["k"] == k:
                writer.add_rtt(k, rtt["person"], rtt["ms"])
                rtt = next(rtts, None)
        return writer.close(trial.outcome)
    except BaseException:
        writer._discard()
        raise


# ---------------------------------------------------------------------------- reading
class _Fault(Exception):
    """What is wrong with one line (the reader adds the file and line number)."""


def _reject_constant(name: str) -> NoReturn:
    """json's hook for NaN and ±Infinity literals: refuse them."""
    raise _Fault(f"non-finite number {name}")


def _lines(path: Path) -> Generator[tuple[int, str], None, None]:
    """(line number, text) of each line; unreadable or broken gzip data → RecordingError."""
    gz = ".gz" in path.suffixes  # x.jsonl.gz, and its x.jsonl.gz.partial while written
    n = 0
    with gzip.open(path, "rt", encoding="utf-8") if gz else open(path, encoding="utf-8") as f:
        try:
            for n, line in enumerate(f, 1):
                yield n, line
        except gzip.BadGzipFile as e:
            raise RecordingError(f"{path}, line {n + 1}: not gzip data (the name ends in .gz): "
                                 f"{e}") from e
        except EOFError as e:
            raise RecordingError(f"{path}, line {n + 1}: truncated gzip data: {e}") from e
        except (OSError, zlib.error) as e:
            raise RecordingError(f"{path}, line {n + 1}: corrupt gzip data: {e}") from e
        except UnicodeDecodeError as e:
            raise RecordingError(f"{path}, line {n + 1}: not UTF-8 text: {e}") from e


def _parse(text: str) -> dict[str, Any]:
    """One line as a JSON object."""
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise _Fault(f"not JSON ({e.msg} at column {e.colno})") from None
    if not isinstance(obj, dict):
        raise _Fault(f"expected a JSON object, got {type(obj).__name__}")
    return obj


def _points(obj: dict[str, Any], key: str, rows: int | None) -> list[list[float]]:
    """``obj[key]`` checked as a list of ``rows`` (any number ≥ 1 if None) finite [x, y]."""
    value = obj[key]
    if not isinstance(value, list) or not value:
        raise _Fault(f'"{key}" must be a non-empty list of [x, y] points')
    if rows is not None and len(value) != rows:
        raise _Fault(f'"{key}" has {len(value)} points, expected {rows}')
    for p in value:
        if not (isinstance(p, list) and len(p) == 2 and all(_is_number(c) for c in p)):
            raise _Fault(f'"{key}" holds {p!r}, not an [x, y] pair of numbers')
        if not all(_finite(c) for c in p):
            raise _Fault(f'"{key}" holds a non-finite number')
    return value


def _header(obj: dict[str, Any]) -> tuple[TaskConfig | None, Any, Any, Any]:
    """Config, seed, drivers and meta of a header line."""
    if obj.get("format") != FORMAT:
        raise _Fault(f"not a {FORMAT} file (format {obj.get('format')!r})")
    missing = [k for k in _HEADER_KEYS if k not in obj]
    if missing:
        raise _Fault(f"header lacks {', '.join(missing)}")
    version = obj["version"]
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise _Fault(f"unknown format version {version!r} (this reader knows {FORMAT_VERSION})")
    config = None
    if obj["config"] is not None:
        try:
            config = TaskConfig.from_dict(obj["config"])
        except ConfigError as e:
            raise _Fault(f"invalid config: {e}") from None
    try:
        _check_header_fields(config, obj["seed"], obj["drivers"], obj["meta"])
    except ValueError as e:
        raise _Fault(str(e)) from None
    return config, obj["seed"], obj["drivers"], obj["meta"]


def _end_line(obj: dict[str, Any], frames: int) -> dict[str, Any]:
    """The outcome of an end line, checked against the ``frames`` frame lines read."""
    if set(obj) != {"end", "frames"}:
        raise _Fault('the end line must hold exactly "end" and "frames"')
    if obj["frames"] != frames or isinstance(obj["frames"], bool):
        raise _Fault(f"end line says {obj['frames']!r} frames, the file has {frames}")
    try:
        _check_outcome(obj["end"], frames)
    except ValueError as e:
        raise _Fault(str(e)) from None
    return cast(dict[str, Any], obj["end"])


class _Row(NamedTuple):
    """One frame line's values, as read."""

    t: float
    h: list[Any]
    ta: list[Any]
    hv: list[Any] | None
    tv: list[Any] | None
    c: list[Any] | None
    ts: list[Any] | None


def _optional_pair(obj: dict[str, Any], keys: frozenset[str], before: bool | None,
                   what: str) -> bool:
    """Whether the optional keys (both or neither) are in the line, as the frames before."""
    has = bool(set(obj) & keys)
    names = " and ".join(f'"{k}"' for k in sorted(keys))
    if has and not keys <= set(obj):
        raise _Fault(f"a frame with {what} must hold both {names}")
    if before is not None and has != before:
        raise _Fault(f"{what} must be recorded in every frame or in none")
    return has


def _frame_line(obj: dict[str, Any], k: int, last: _Row | None, n_targets: int | None) -> _Row:
    """Frame line ``k``, checked against what the frames before fixed."""
    keys = set(obj)
    if not _FRAME_KEYS <= keys or not keys <= _FRAME_KEYS | _VELOCITY_KEYS | _LIVE_KEYS:
        raise _Fault(f"a frame line holds k, t, h, ta (and optionally hv, tv, c, ts), got "
                     f"{', '.join(sorted(keys))}")
    if obj["k"] != k or isinstance(obj["k"], bool):
        raise _Fault(f"frame {obj['k']!r} out of order (expected frame {k})")
    t = obj["t"]
    if not (_is_number(t) and _finite(t)):
        raise _Fault(f'"t" must be a finite number, got {t!r}')
    if last is not None and t <= last.t:
        raise _Fault(f"time {t!r} s is not after the previous frame's {last.t!r} s")
    has_vel = _optional_pair(obj, _VELOCITY_KEYS, None if last is None else last.hv is not None,
                             "velocities")
    live = _optional_pair(obj, _LIVE_KEYS, None if last is None else last.c is not None,
                          "commands and ticks")
    ta = _points(obj, "ta", n_targets if last is None else len(last.ta))
    ts = None
    if live:
        ts = obj["ts"]
        if not (isinstance(ts, list) and len(ts) == 2
                and all(_is_number(v) and _finite(v) for v in ts)):
            raise _Fault(f'"ts" must be [scheduled, actual], two finite numbers, got {ts!r}')
    return _Row(
        t,
        _points(obj, "h", 2),
        ta,
        _points(obj, "hv", 2) if has_vel else None,
        _points(obj, "tv", len(ta)) if has_vel else None,
        _points(obj, "c", 2) if live else None,
        ts,
    )


def _input_line(obj: dict[str, Any], frames: int) -> dict[str, Any]:
    """The event of an input line, which must follow the frame its "k" names."""
    if set(obj) != {"in"}:
        raise _Fault('an input line must hold exactly "in"')
    try:
        _check_inputs([obj["in"]], frames)
    except ValueError as e:
        raise _Fault(str(e)) from None
    if obj["in"]["k"] != frames - 1:
        raise _Fault(f"input event for frame {obj['in']['k']} after frame {frames - 1}")
    return cast(dict[str, Any], obj["in"])


def _rtt_line(obj: dict[str, Any], frames: int,
              before: list[dict[str, Any]]) -> dict[str, Any]:
    """The round trip of an rtt line, which must follow the frame its "k" names (``before``:
    the round trip read before it, if any)."""
    if set(obj) != {"rtt"}:
        raise _Fault('a round-trip line must hold exactly "rtt"')
    try:
        _check_rtts([*before, obj["rtt"]], frames)
    except ValueError as e:
        raise _Fault(str(e)) from None
    if obj["rtt"]["k"] != frames - 1:
        raise _Fault(f"round trip for frame {obj['rtt']['k']} after frame {frames - 1}")
    return cast(dict[str, Any], obj["rtt"])


def read_trial(path: str | os.PathLike[str]) -> Trial:
    """Read and validate a recording (gzip when the name ends in .gz).

    Any fault raises RecordingError naming the file, the line and what is wrong; a file that
    ends before its end line is reported as truncated. A half-read trial is never returned.
    """
    return _read(Path(path), partial=False)


def read_partial_trial(path: str | os.PathLike[str]) -> Trial:
    """Read what a cut-off recording holds (a ``.partial`` file left by a crash): every
    complete frame up to the first broken or missing line, outcome ``"ended": "incomplete"``
    (never a success). A broken header still raises RecordingError; so does a file with no
    frame."""
    return _read(Path(path), partial=True)


def _read(path: Path, partial: bool) -> Trial:
    header: tuple[TaskConfig | None, Any, Any, Any] | None = None
    rows: list[_Row] = []
    inputs: list[dict[str, Any]] = []
    rtts: list[dict[str, Any]] = []
    end: dict[str, Any] | None = None
    n = 0
    cut: str | None = None
    with closing(_lines(path)) as lines:
        try:
            for n, text in lines:
                try:
                    obj = _parse(text)
                    if header is None:
                        header = _header(obj)
                    elif end is not None:
                        raise _Fault("data after the end line")
                    elif "end" in obj:
                        end = _end_line(obj, len(rows))
                    elif "in" in obj:
                        inputs.append(_input_line(obj, len(rows)))
                    elif "rtt" in obj:
                        rtts.append(_rtt_line(obj, len(rows), rtts[-1:]))
                    else:
                        n_targets = header[0].n_targets if header[0] is not None else None
                        rows.append(_frame_line(obj, len(rows), rows[-1] if rows else None,
                                                n_targets))
                except _Fault as e:
                    if not partial or header is None:
                        raise RecordingError(f"{path}, line {n}: {e}") from None
                    cut = f"line {n}: {e}"
                    break
        except RecordingError as e:  # unreadable data (e.g. a gzip stream cut mid-block)
            if not partial or header is None:
                raise
            cut = str(e)
    if header is None:
        raise RecordingError(f"{path}, line 1: empty file (no header)")
    if end is None and not partial:
        raise RecordingError(f"{path}, line {n}: truncated: no end line after "
                             f"{len(rows)} frame(s)")
    if partial:
        if not rows:
            raise RecordingError(f"{path}: no complete frame to recover")
        why = cut or "it ends without its end line"
        cut_off = Outcome(False, None, "incomplete", f"the recording was cut off ({why})")
        end = {**cut_off.to_dict(), "frames": len(rows)}
        inputs = [e for e in inputs if e["k"] < len(rows)]
        rtts = [r for r in rtts if r["k"] < len(rows)]
    assert end is not None  # the end line, or the cut-off outcome made above
    config, seed, drivers, meta = header
    velocities = bool(rows) and rows[0].hv is not None
    live = bool(rows) and rows[0].c is not None
    try:
        return Trial(
            config=config,
            seed=seed,
            drivers=drivers,
            time_s=np.array([r.t for r in rows]),
            herder_pos=np.array([r.h for r in rows]),
            target_pos=np.array([r.ta for r in rows]),
            herder_vel=np.array([r.hv for r in rows]) if velocities else None,
            target_vel=np.array([r.tv for r in rows]) if velocities else None,
            commands=np.array([r.c for r in rows]) if live else None,
            tick_s=np.array([r.ts for r in rows]) if live else None,
            inputs=inputs,
            rtt=rtts,
            outcome=end,
            meta=meta,
        )
    except ValueError as e:
        raise RecordingError(f"{path}: {e}") from None
