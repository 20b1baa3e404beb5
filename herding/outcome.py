"""How a trial ended: the one classifier every path uses, and its record.

``classify_outcome`` reads a trial's final state (its success frame and whether it is done) and
the reason it was stopped, if it was: the evaluation, the co-play session, the headless re-run
and the recording's end line all get their outcome from it. ``Outcome`` is the result; its
``to_dict`` is what a recording's end line holds, and ``Outcome.from_dict`` is how a reader
checks an end line with the same types.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, get_args

from herding.config import TaskConfig
from herding.errors import InputError
from herding.world import WorldState

__all__ = ["ENDINGS", "Ending", "Outcome", "classify_outcome"]

Ending = Literal["success", "time limit", "aborted", "incomplete"]
"""How a trial ended: its success criterion was met; its time ran out; it was stopped (a person
left, a fault, the server shut down; ``abort_reason`` says which); or its recording was cut off
(a crash; only a recovered recording says so)."""
ENDINGS: tuple[str, ...] = get_args(Ending)


@dataclass(frozen=True)
class Outcome:
    """One trial's outcome.

    success: the success hold was reached. completion_time_s: when it was, s from the start
    (success_frame · dt), None without success. ended: one of ``ENDINGS``. abort_reason: why
    an "aborted" or "incomplete" trial stopped, None otherwise.
    """

    success: bool
    completion_time_s: float | None
    ended: Ending
    abort_reason: str | None = None

    def __post_init__(self) -> None:
        """Refuse values of the wrong type or that contradict each other (ValueError)."""
        if not isinstance(self.success, bool):
            raise InputError(f"outcome success must be true or false, got {self.success!r}")
        done = self.completion_time_s
        if done is not None and not (isinstance(done, (int, float))
                                     and not isinstance(done, bool) and _finite(done)
                                     and done >= 0):
            raise InputError(f"outcome completion_time_s must be a time >= 0 s or None, got "
                             f"{done!r}")
        if (done is not None) != self.success:
            raise InputError(f"outcome completion_time_s={done!r} with success={self.success}: "
                             "a time is given exactly when the trial succeeded")
        if self.ended not in ENDINGS:
            raise InputError(f"outcome ended must be one of {', '.join(ENDINGS)}, got "
                             f"{self.ended!r}")
        if self.ended == "success" and not self.success:
            raise InputError('outcome ended "success" without success')
        stopped = self.ended in ("aborted", "incomplete")
        if stopped != isinstance(self.abort_reason, str):
            raise InputError(f"outcome abort_reason must be a string exactly when the trial was "
                             f"aborted or cut off, got {self.abort_reason!r} for {self.ended!r}")

    def to_dict(self) -> dict[str, Any]:
        """The JSON-native fields, as a recording's end line holds them (in this order)."""
        return {"success": self.success, "completion_time_s": self.completion_time_s,
                "ended": self.ended, "abort_reason": self.abort_reason}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Outcome:
        """The outcome fields of an end line (other keys are ignored); ValueError if any is
        missing or invalid."""
        missing = [k for k in ("success", "completion_time_s", "ended") if k not in data]
        if missing:
            raise InputError(f"outcome lacks {', '.join(missing)}")
        return cls(data["success"], data["completion_time_s"], data["ended"],
                   data.get("abort_reason"))


def _finite(value: float) -> bool:
    """True for a finite number (an int too large for a float counts as non-finite)."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def classify_outcome(final: WorldState, config: TaskConfig, abort_reason: str | None = None,
                     world: int = 0) -> Outcome:
    """The outcome of trial ``world`` of ``final``, its state when it stopped.

    With an ``abort_reason`` it was aborted (whatever its state); otherwise it must have ended:
    "success" once the success frame was reached, "time limit" when its time ran out.
    completion_time_s is success_frame · config.dt, s. ValueError for a trial that has
    neither ended nor a reason to have stopped.
    """
    success_frame = int(final.success_frame[world])
    success = success_frame >= 0
    completion = success_frame * config.dt if success else None
    if abort_reason is not None:
        return Outcome(success, completion, "aborted", abort_reason)
    if success:
        return Outcome(True, completion, "success")
    if not bool(final.done[world]):
        raise InputError(f"trial {world} is at frame {int(final.frame[world])} and has not "
                         "ended: give the reason it was stopped")
    return Outcome(False, None, "time limit")
