"""Where the server's files are, in a source checkout, an editable or a wheel install alike."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["web_dir"]


def web_dir() -> Path:
    """The folder of the pages (the ``web`` package's data: index.html, play.js, ...)."""
    folder = resources.files("web")
    if not isinstance(folder, Path):  # e.g. a zipped install: StaticFiles needs a real folder
        raise RuntimeError(f"the pages are not in a folder on disk ({folder!r})")
    return folder
