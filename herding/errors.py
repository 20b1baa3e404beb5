"""The project's error for its user's mistakes.

``InputError`` is what every module raises when what it was given is wrong: a value out of
its range, a file that is not what it should be, an unknown name. The command line prints it
as one line and exits 2 (``server.cli.USER_ERRORS``); any other exception is a bug and shows
its traceback. It is a ``ValueError``, so code that catches ``ValueError`` still catches it,
and every error class of the project (``herding.config.ConfigError``,
``herding.record.RecordingError``, ``server.protocol.ProtocolError``, ...) derives from it.
This module imports nothing.
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """What the user gave is wrong (the message says what, and what would be right)."""
