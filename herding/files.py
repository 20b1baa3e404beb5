"""Writing a file atomically: readers (and a crash) see the old file or the new one, never half.

``atomic_write(path, data)`` writes ``data`` (text or bytes), or lets a callback write the file
(``atomic_write(path, lambda tmp: model.save(tmp))``), to a temporary file in the same folder,
flushes it to disk (fsync), renames it over ``path`` (``os.replace``, atomic on POSIX and
Windows within one file system) and syncs the folder, so the rename survives a power cut too.

``held_alone(folder)`` keeps a second process out of a folder that a long, resumable command
(``herding tune``, ``herding reproduce``) is writing.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from herding.errors import InputError

__all__ = ["atomic_write", "atomic_write_json", "fsync_folder", "held_alone"]


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def fsync_folder(folder: Path) -> None:
    """Persist a rename in ``folder`` (where the OS lets a folder be opened; not on Windows)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | Path, data: str | bytes | Callable[[Path], Any],
                 encoding: str = "utf-8") -> Path:
    """Write ``path`` atomically; returns it. ``data``: text (``encoding``), bytes, or a callback
    that creates and writes the file at the temporary path it is given (a path that does not
    exist yet, so writers that open exclusively work too; it ends in ``path``'s own suffix, so
    writers that choose a format by the suffix, such as ``savefig`` or SB3's ``save``, keep it).
    The folder is created if missing. If writing fails, the temporary file is removed and
    ``path`` is left as it was; a process killed mid-write leaves at most a hidden
    ``.NAME.*.part`` file beside it. The file gets the usual permissions (the umask's, not
    ``tempfile``'s private 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{secrets.token_hex(8)}.part{path.suffix}")
    try:
        if callable(data):
            data(tmp)
        else:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            with os.fdopen(fd, "wb") as f:
                f.write(data.encode(encoding) if isinstance(data, str) else data)
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_folder(path.parent)
    return path


def atomic_write_json(path: str | Path, data: Any, indent: int = 2) -> Path:
    """``data`` as indented JSON with a final newline, written atomically; returns the path."""
    return atomic_write(path, json.dumps(data, indent=indent) + "\n")


@contextlib.contextmanager
def held_alone(folder: Path, what: str) -> Iterator[None]:
    """Hold ``folder`` for this process for the block: an exclusive ``flock`` on
    ``folder/.lock`` (which then says ``what`` runs there, e.g. "a search", and this process's
    id), released when the block ends or the process dies. If another process holds it, raise
    ``InputError`` at once, naming what runs there, rather than letting two write the same
    files."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "a+") as guard:
        try:
            fcntl.flock(guard, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            guard.seek(0)
            holder = guard.read().strip() or "another process"
            raise InputError(f"{folder} is in use by {holder}; wait for it to end, or stop "
                             "it, and run the command again") from None
        guard.truncate(0)
        guard.write(f"{what} (process {os.getpid()})\n")
        guard.flush()
        yield
