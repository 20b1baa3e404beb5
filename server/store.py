"""Where the server keeps what it records: trial files, and who came in which order.

Recordings live under one folder, one sub-folder per participant, in the ``herding.record``
format (``*.jsonl.gz``; a trial still being written, or cut off by a crash, is
``*.jsonl.gz.partial``). ``list_recordings`` summarises each from its header and end line
(status "complete", or "incomplete" without one; the server shows a trial it is writing now as
"recording");
``recording_path`` resolves a name from a URL without ever leaving the folder.
``recover_partials`` finishes, at start, the recordings a crash cut off; ``FolderLock``
keeps a second server off a folder one is using.
``Participants`` numbers participants per protocol in order of first arrival (for
counterbalancing), kept in ``participants.json`` in the same folder.
"""

from __future__ import annotations

import errno
import fcntl
import gzip
import io
import json
import os
import shutil
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from herding.errors import InputError
from herding.files import atomic_write_json, fsync_folder
from herding.record import RecordingError
from herding.salvage import salvage_partial
from server.export import csv_table
from server.ids import WORKER_NAME

__all__ = [
    "CSV_COLUMNS",
    "MIN_FREE_BYTES",
    "FolderLock",
    "Participants",
    "check_writable",
    "list_recordings",
    "locked",
    "recording_path",
    "recordings_csv",
    "recover_partial",
    "recover_partials",
    "worker_holds",
]

CSV_COLUMNS = (
    "path", "status", "participant", "participants", "session", "protocol", "block", "trial",
    "of", "practice", "predict", "partner", "partner_sha256", "seed", "success",
    "completion_time_s",
    "ended", "abort_reason", "frames", "fell_behind", "ticks_behind", "tick_lateness_p99_ms",
    "tick_lateness_max_ms", "schedule_lost_s", "rtt_median_ms", "rtt_p95_ms", "rtt_pings",
    "bytes", "modified_unix",
)
"""The columns of the experimenter's recordings table (CSV and JSON). ``status``: "complete"
(the trial ran to its end: success or the time limit), "aborted" (stopped, e.g. a person left
for good), "incomplete" (cut off by a crash; recovered, or not yet), or "recording" (being
written now). ``participants``: every person who drove a herder (``;`` between them in CSV).
The data-quality flags come from the end line (empty where it lacks them, as a recording being
written, or one older than the flag, does): ``fell_behind`` (a tick ran more than one period
late, or the schedule moved on), ``ticks_behind``, the tick lateness p99 and max (ms),
``schedule_lost_s`` (s the schedule moved on), and the slowest person's round trip to the
server, median and p95 (ms), over ``rtt_pings`` round trips (``herding.record.rtt_summary``).
``predict``: whether the page drew the person's own herder ahead of the frames (the block's
``predict``; empty for a recording older than the option)."""


@contextmanager
def locked(path: Path) -> Iterator[None]:
    """Hold ``path``'s lock (an exclusive ``flock`` on ``path`` + ``.lock``, waited for) for
    the block: the workers of one server, and the threads of one, change the file ``path``
    one at a time (read, change, write atomically) while each holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as guard:
        fcntl.flock(guard, fcntl.LOCK_EX)  # released when the file closes
        yield


class Participants:
    """Numbers participants 0, 1, 2, ... per protocol, in order of first arrival (persisted).
    The workers of one server share the register: each change is made holding its lock
    (``locked``), so two processes never change it at once."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / "participants.json"
        self._lock = threading.Lock()

    def _load(self) -> dict[str, list[str]]:
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as err:
            raise OSError(f"{self.path}: unreadable participant register: {err}") from None
        if not isinstance(data, dict):
            raise OSError(f"{self.path}: the participant register is not a JSON object")
        return data

    def number(self, protocol: str, participant: str) -> int:
        """The participant's number within the protocol (a returning participant keeps it)."""
        with self._lock, locked(self.path):
            data = self._load()
            seen = data.setdefault(protocol, [])
            if participant not in seen:
                seen.append(participant)
                atomic_write_json(self.path, data, indent=1)
            return seen.index(participant)


MIN_FREE_BYTES = 200 * 1024 * 1024
"""A trial is started only with this much free space in the recordings folder, bytes (a
90 s trial takes about 0.3 MB; the margin keeps the disk from filling mid-session)."""


def check_writable(folder: Path) -> None:
    """Raise OSError, saying why, unless trials can be recorded in ``folder``: it can be
    created, a file can be written in it, and at least ``MIN_FREE_BYTES`` are free."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-test-{os.getpid()}-{threading.get_ident()}"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as err:
        raise OSError(f"cannot record in {folder}: {err.strerror or err}") from None
    free = shutil.disk_usage(folder).free
    if free < MIN_FREE_BYTES:
        raise OSError(f"cannot record in {folder}: only {free / 2**20:.0f} MB free (a trial "
                      f"starts with at least {MIN_FREE_BYTES / 2**20:.0f} MB)")


class FolderLock:
    """A lock on a recordings folder, held until ``release`` or the process ends, however it
    ends: a second server on the same folder would "recover" the first one's live trials.

    A server alone (``worker=""``) holds ``FOLDER/.lock`` exclusively (``flock``; the file
    holds its pid). A worker of a server with several (``herding serve --workers``, or a host
    of a multi-host deployment) holds ``.lock`` shared, with the other workers, and
    ``FOLDER/.lock-WORKER`` exclusively (with its pid): workers of different names share the
    folder, two of one name never do, and a lone server never runs beside workers."""

    def __init__(self, folder: Path, worker: str = "", owner: int | None = None) -> None:
        """OSError naming the folder and the other server's pid if another process holds it.
        owner: the pid to name as the server holding the folder (a worker's front), if not
        this process's."""
        self.path = folder / ".lock"
        self.owner = owner or os.getpid()
        self._files: list[io.TextIOWrapper] = []
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if worker:
                self._take(folder, ".lock", fcntl.LOCK_SH)
                self._take(folder, f".lock-{worker}", fcntl.LOCK_EX)
            else:
                self._take(folder, ".lock", fcntl.LOCK_EX)
        except OSError:
            self.release()
            raise

    def _take(self, folder: Path, name: str, mode: int) -> None:
        """Lock ``folder/name`` in ``mode`` (without waiting); an exclusive holder writes its
        owner's pid there."""
        try:
            f = open(folder / name, "a+", encoding="utf-8")
        except OSError as err:
            raise OSError(f"cannot record in {folder}: {err.strerror or err}") from None
        try:
            fcntl.flock(f, mode | fcntl.LOCK_NB)
        except OSError as err:
            f.seek(0)
            owner = f.read().strip() or "unknown"
            f.close()
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise OSError(f"cannot lock the recordings folder {folder} "
                              f"({err.strerror or err}): use a local folder") from None
            if name == ".lock" and mode == fcntl.LOCK_EX:
                owner = _worker_pids(folder) or owner
            raise OSError(f"another server (pid {owner}) is using the recordings folder "
                          f"{folder}: stop it, or give this one another folder "
                          "(--recordings)") from None
        if mode == fcntl.LOCK_EX:
            f.seek(0)
            f.truncate()
            f.write(f"{self.owner}\n")
            f.flush()
        self._files.append(f)

    def release(self) -> None:
        """Let another server use the folder (the lock files stay, unlocked)."""
        for f in self._files:
            f.close()  # closing the file releases its lock
        self._files = []


def _holder(path: Path) -> str | None:
    """The pid a lock file names if a process holds it exclusively now, else None."""
    with open(path, "a+", encoding="utf-8") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            return f.read().strip() or "unknown"
    return None


def _worker_pids(folder: Path) -> str:
    """The pids of the servers whose workers hold ``folder`` (as their locked ``.lock-WORKER``
    files name them), comma-separated; "" if none does."""
    pids: list[str] = []
    for path in sorted(folder.glob(".lock-*")):
        pid = _holder(path)
        if pid is not None and pid not in pids:
            pids.append(pid)
    return ", ".join(pids)


def worker_holds(folder: Path, session: str) -> bool:
    """Whether the worker whose session id ``session`` is (``WORKER.SECRET``) holds ``folder``
    now: a partial recording of a live worker's session is a trial it is writing, not one a
    crash cut off (a worker recovers its own cut-off trials when it starts)."""
    worker = session.rpartition(".")[0]
    if not WORKER_NAME.fullmatch(worker) or not (folder / f".lock-{worker}").is_file():
        return False
    return _holder(folder / f".lock-{worker}") is not None


def _header_line(path: Path) -> bytes | None:
    """The first line of a gzip recording, or None if it cannot be read."""
    try:
        with gzip.open(path, "rb") as f:
            return f.readline()
    except (OSError, EOFError):
        return None


def recover_partials(folder: Path, worker: str = "") -> list[tuple[Path, str]]:
    """Finish the recordings a crash left half-written (``*.jsonl.gz.partial``): all of them,
    or with ``worker``, only that worker's (their names hold its session ids, ``-WORKER.``).

    Each is read up to its last flushed frame (``herding.salvage.salvage_partial``: a
    60,000-frame trial in well under a second) and published under its final name with the
    outcome ``"ended": "incomplete"``; the original is then renamed ``*.jsonl.gz.crashed``
    beside it. Each step leaves the folder in a state the next call finishes, so a crash or a
    kill during recovery loses nothing: the recovered file is written under a temporary name
    and renamed into place; a partial whose recovered file is already in place (same header)
    is only renamed; and a ``.crashed`` file left with no recording beside it (by a server
    killed in recovery before this scheme) is recovered from. Only the server (or worker) that
    holds the folder's ``FolderLock`` may call it: another's live trials are partials too. Returns
    (file, what happened) for each; a file that cannot be recovered is left as it is and
    reported.
    """
    done: list[tuple[Path, str]] = []
    if not folder.is_dir():
        return done
    mine = f"*-{worker}.*" if worker else "*"
    for stale in folder.rglob(f".{mine}.jsonl.gz.recovering.gz*"):
        stale.unlink(missing_ok=True)  # left by a recovery that was cut off
    sources = sorted(folder.rglob(f"{mine}.jsonl.gz.partial"))
    sources += sorted(p for p in folder.rglob(f"{mine}.jsonl.gz.crashed")
                      if not p.with_name(p.name.removesuffix(".crashed")).exists()
                      and not p.with_name(p.name.removesuffix(".crashed") + ".partial").exists())
    for source in sources:
        try:
            done.append(recover_partial(source))
        except (RecordingError, OSError) as err:
            done.append((source, f"not recovered: {err}"))
    return done


def recover_partial(source: Path, note: dict[str, Any] | None = None) -> tuple[Path, str]:
    """Recover one cut-off recording (``*.jsonl.gz.partial``, or a ``.crashed`` one left
    alone), as ``recover_partials`` does: (the recording published, what happened). note:
    more fields for its end line (``herding.salvage.salvage_partial``). RecordingError or
    OSError if it cannot be recovered now; it is then left as it is, for the next try."""
    final = source.with_name(source.name.removesuffix(".partial").removesuffix(".crashed"))
    crashed = final.with_name(final.name + ".crashed")
    tmp = final.with_name(f".{final.name}.recovering.gz")  # never listed nor served
    try:
        if final.exists():
            if _header_line(final) != _header_line(source) or _ends(final)[1] is None:
                raise RecordingError(f"{final.name} already exists and is another recording")
            what = "was recovered before; the original is now kept as .crashed"
        else:
            frames = salvage_partial(source, tmp, note)
            os.replace(tmp, final)
            what = f"recovered {frames} frames, marked incomplete"
        if source != crashed:
            os.replace(source, crashed)
        fsync_folder(final.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return final, what


def recording_path(folder: Path, name: str) -> Path:
    """The file ``name`` (relative, as listed) inside ``folder``; ValueError if it would leave
    the folder or is not a recording, FileNotFoundError if there is none."""
    root = folder.resolve()
    if "\x00" in name or name.startswith(("/", "\\")):
        raise InputError(f"not a recording name: {name!r}")
    path = (root / name).resolve()
    if root not in path.parents:
        raise InputError(f"not a recording name: {name!r}")
    if not (path.name.endswith(".jsonl.gz") or path.name.endswith(".jsonl.gz.partial")):
        raise InputError(f"not a recording name: {name!r}")
    if not path.is_file():
        raise FileNotFoundError(name)
    return path


def _ends(path: Path) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The header and, if the file is complete, the end line of a recording."""
    first = last = None
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            for line in f:
                if first is None:
                    first = line
                last = line
    except (OSError, EOFError, UnicodeDecodeError):
        pass  # a partial file ends mid-stream; what was read is what there is
    header = end = None
    try:
        header = json.loads(first) if first else None
        tail = json.loads(last) if last and last is not first else None
        end = tail if isinstance(tail, dict) and "end" in tail else None
    except ValueError:
        pass
    return header, end


_ENDS: dict[str, tuple[int, int, tuple[Any, Any]]] = {}
"""Header and end line of each recording listed, by path, with the size and mtime (ns) they
were read at: a listing re-reads only the files that changed since the last one. It holds one
entry per file present at the last listing of its folder (``list_recordings`` drops the
others), however often a file being written is listed."""


def _cached_ends(path: Path, stat: os.stat_result) -> tuple[Any, Any]:
    key = str(path)
    cached = _ENDS.get(key)
    if cached is None or cached[:2] != (stat.st_size, stat.st_mtime_ns):
        cached = (stat.st_size, stat.st_mtime_ns, _ends(path))
        _ENDS[key] = cached
    return cached[2]


def _summary(folder: Path, path: Path) -> dict[str, Any]:
    stat = path.stat()
    header, end = _cached_ends(path, stat)
    meta = header.get("meta", {}) if isinstance(header, dict) else {}
    drivers = header.get("drivers", []) if isinstance(header, dict) else []
    position = meta.get("position", {}) if isinstance(meta, dict) else {}
    partner = next((d for d in drivers if isinstance(d, dict) and d.get("name") != "human"),
                   {"name": "human"} if drivers else {})
    outcome = end["end"] if end and isinstance(end["end"], dict) else {}
    lateness = outcome.get("tick_lateness_ms")
    lateness = lateness if isinstance(lateness, dict) else {}
    ended = outcome.get("ended")
    people = meta.get("participants")
    if not isinstance(people, list):  # recordings before the list was kept
        people = [d.get("participant") for d in drivers
                  if isinstance(d, dict) and d.get("name") == "human" and d.get("participant")]
    return {
        "path": path.relative_to(folder).as_posix(),
        "status": ("incomplete" if not end or ended == "incomplete" else
                   "aborted" if ended == "aborted" else "complete"),
        "participant": meta.get("participant"),
        "participants": [str(p) for p in people if p],
        "session": meta.get("session"),
        "protocol": meta.get("protocol"),
        "block": position.get("block"),
        "trial": position["trial"] + 1 if "trial" in position else None,
        "of": position.get("of"),
        "practice": position.get("practice"),
        "predict": meta.get("predict"),
        "partner": meta.get("partner", partner.get("name")),
        "partner_sha256": partner.get("sha256"),
        "seed": header.get("seed") if isinstance(header, dict) else None,
        "success": outcome.get("success"),
        "completion_time_s": outcome.get("completion_time_s"),
        "ended": ended,
        "abort_reason": outcome.get("abort_reason"),
        "frames": outcome.get("frames"),
        "fell_behind": outcome.get("fell_behind"),
        "ticks_behind": outcome.get("ticks_behind"),
        "tick_lateness_p99_ms": lateness.get("p99"),
        "tick_lateness_max_ms": lateness.get("max"),
        "schedule_lost_s": outcome.get("schedule_lost_s"),
        "rtt_median_ms": outcome.get("rtt_median_ms"),
        "rtt_p95_ms": outcome.get("rtt_p95_ms"),
        "rtt_pings": outcome.get("rtt_pings"),
        "bytes": stat.st_size,
        "modified_unix": stat.st_mtime,
    }


def list_recordings(folder: Path) -> list[dict[str, Any]]:
    """One summary per recording under ``folder`` (columns ``CSV_COLUMNS``), oldest first."""
    if not folder.is_dir():
        return []
    paths = [p for p in folder.rglob("*") if p.is_file() and (
        p.name.endswith(".jsonl.gz") or p.name.endswith(".jsonl.gz.partial"))]
    rows = []
    for p in paths:
        try:
            rows.append(_summary(folder, p))
        except FileNotFoundError:  # published or recovered while we listed
            continue
    inside, present = str(folder) + os.sep, {str(p) for p in paths}
    for key in [k for k in list(_ENDS) if k.startswith(inside) and k not in present]:
        _ENDS.pop(key, None)  # renamed or removed since it was listed
    return sorted(rows, key=lambda r: (r["modified_unix"], r["path"]))


def recordings_csv(rows: list[dict[str, Any]]) -> str:
    """The recordings table as CSV text, its cells safe in a spreadsheet
    (``server.export.neutral``; the raw values are in the recordings)."""
    return csv_table(CSV_COLUMNS, ({**row, "participants": ";".join(row.get("participants")
                                                                     or [])} for row in rows),
                     extra="ignore")
