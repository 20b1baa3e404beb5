"""Experiment protocols: which trials a participant plays, with whom, in what order.

A protocol is a TOML file (example: ``server/protocols/example.toml``)::

    name = "ts-vs-dpmp"                 # letters, digits, - and _
    description = "Free text shown to the experimenter."
    order = "counterbalanced"           # or "fixed" (default)

    [[block]]
    name = "practice"
    partner = "dpmp"                    # dpmp, dpmp-coc, ts, ad, still, a model .zip, or human
    preset = "paper"                    # a task preset (``herding presets``)
    trials = 2
    practice = true                     # practice blocks stay first, in file order
    seed = 100                          # trial i of the block uses seed + i ...

    [[block]]
    name = "with-ts"
    partner = "ts"
    trials = 10
    seeds = [5000, 5001, 5002, 5003, 5004, 5005, 5006, 5007, 5008, 5009]   # ... or list them
    set = { trial_length_s = 60.0 }     # task fields changed for this block
    seat = 0                            # the participant drives herder 0 (bottom) or 1 (top)

``order = "counterbalanced"`` rotates the non-practice blocks by a balanced Latin square over
participants: the n-th participant (counted from 0, in order of first arrival) gets row
n mod m, with m the number of blocks when it is even and twice it when it is odd (the square
and its mirror), so each block appears in each position equally often and each block follows
each other block equally often.

``load_protocol`` validates everything (unknown keys, types, presets, task fields, partner
names, seed counts) and raises ``ProtocolError`` naming the file and the field.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from herding.config import PRESETS, ConfigError, TaskConfig, preset

__all__ = [
    "Block",
    "Protocol",
    "ProtocolError",
    "TrialPlan",
    "latin_square_row",
    "load_protocol",
    "quick_protocol",
]

NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
"""Protocol, block and participant names: letters, digits, - and _, 1 to 64 characters."""
MAX_TRIALS = 1000
"""The most trials a block may hold."""


class ProtocolError(ValueError):
    """A protocol file is invalid; the message names the file and the field."""


@dataclass(frozen=True)
class Block:
    """Consecutive trials with one partner on one task."""

    name: str
    partner: str
    config: TaskConfig
    seeds: tuple[int, ...]
    practice: bool = False
    seat: int = 0

    @property
    def trials(self) -> int:
        """Number of trials in the block."""
        return len(self.seeds)


@dataclass(frozen=True)
class TrialPlan:
    """One trial of a participant's run: what to play and where it sits in the protocol."""

    index: int
    """0-based position in the participant's run."""
    total: int
    """Trials in the run."""
    block: Block
    block_position: int
    """0-based position of the block in this participant's order."""
    trial_in_block: int
    seed: int

    def describe(self) -> dict[str, Any]:
        """JSON-native, for recordings."""
        return {"trial": self.index, "of": self.total, "block": self.block.name,
                "block_position": self.block_position, "trial_in_block": self.trial_in_block,
                "practice": self.block.practice, "seat": self.block.seat}


@dataclass(frozen=True)
class Protocol:
    """A validated experiment protocol."""

    name: str
    blocks: tuple[Block, ...]
    order: str = "fixed"
    description: str = ""
    source: str = ""
    """Where it was read from (a file path), for messages and recordings."""
    partners: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "partners", tuple(sorted({b.partner for b in self.blocks})))

    @property
    def needs_second_person(self) -> bool:
        """Whether any block is played with a human partner."""
        return "human" in self.partners

    def block_order(self, participant_number: int) -> list[Block]:
        """The blocks in the order participant number n (0-based) plays them."""
        practice = [b for b in self.blocks if b.practice]
        main = [b for b in self.blocks if not b.practice]
        if self.order == "counterbalanced" and main:
            main = [main[i] for i in latin_square_row(len(main), participant_number)]
        return practice + main

    def plan(self, participant_number: int) -> list[TrialPlan]:
        """Every trial participant number n plays, in order."""
        blocks = self.block_order(participant_number)
        total = sum(b.trials for b in blocks)
        out: list[TrialPlan] = []
        for position, block in enumerate(blocks):
            for i, seed in enumerate(block.seeds):
                out.append(TrialPlan(len(out), total, block, position, i, seed))
        return out


def latin_square_row(n: int, row: int) -> list[int]:
    """Row ``row mod n`` (or of 2n for odd n) of a balanced Latin square over n conditions.

    For even n the classic Williams design: 0, 1, n−1, 2, n−2, ... shifted by the row. For odd n
    the square and its mirror are used in turn (2n rows), which balances first-order carry-over.
    """
    if n < 1:
        raise ValueError("a Latin square needs at least one condition")
    base = [0]
    lo, hi = 1, n - 1
    take_lo = True
    while len(base) < n:
        base.append(lo if take_lo else hi)
        if take_lo:
            lo += 1
        else:
            hi -= 1
        take_lo = not take_lo
    rows = n if n % 2 == 0 else 2 * n
    r = row % rows
    seq = [(b + r) % n for b in base]
    return seq[::-1] if r >= n else seq


_TOP_KEYS = {"name", "description", "order", "block"}
_BLOCK_KEYS = {"name", "partner", "preset", "trials", "practice", "seed", "seeds", "set", "seat"}


def _fail(source: str, where: str, message: str) -> ProtocolError:
    return ProtocolError(f"{source}: {where}: {message}")


def _block(raw: Any, where: str, source: str, check_partner: Callable[[str], None]) -> Block:
    """One validated block from its TOML table."""
    if not isinstance(raw, dict):
        raise _fail(source, where, "must be a table ([[block]])")
    unknown = set(raw) - _BLOCK_KEYS
    if unknown:
        raise _fail(source, where, f"unknown field(s) {', '.join(sorted(unknown))}; known: "
                    f"{', '.join(sorted(_BLOCK_KEYS))}")
    name = raw.get("name")
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise _fail(source, f"{where}.name", "required: letters, digits, - and _ (1–64)")
    where = f"block {name!r}"
    partner = raw.get("partner")
    if not isinstance(partner, str):
        raise _fail(source, f"{where}.partner", "required: a partner name")
    try:
        check_partner(partner)
    except ValueError as err:
        raise _fail(source, f"{where}.partner", str(err)) from None
    preset_name = raw.get("preset", "paper")
    if preset_name not in PRESETS:
        raise _fail(source, f"{where}.preset", f"unknown preset {preset_name!r}; choose one of "
                    f"{', '.join(sorted(PRESETS))}")
    changes = raw.get("set", {})
    if not isinstance(changes, dict):
        raise _fail(source, f"{where}.set", "must be a table of task fields")
    try:
        config = preset(preset_name, **changes)
    except (ConfigError, TypeError) as err:
        raise _fail(source, f"{where}.set", str(err)) from None
    if "seeds" in raw and "seed" in raw:
        raise _fail(source, where, "give seed (the first) or seeds (a list), not both")
    trials = raw.get("trials")
    if "seeds" in raw:
        seeds = raw["seeds"]
        if not (isinstance(seeds, list) and seeds and all(
                isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**63
                for s in seeds)):
            raise _fail(source, f"{where}.seeds", "must be a non-empty list of integers >= 0")
        if trials is not None and trials != len(seeds):
            raise _fail(source, f"{where}.trials", f"is {trials} but {len(seeds)} seeds are "
                        "listed")
        trials = len(seeds)
    if not isinstance(trials, int) or isinstance(trials, bool) or not 1 <= trials <= MAX_TRIALS:
        raise _fail(source, f"{where}.trials", f"required: an integer 1 .. {MAX_TRIALS}")
    if "seeds" not in raw:
        first = raw.get("seed", 0)
        if not isinstance(first, int) or isinstance(first, bool) or not 0 <= first < 2**62:
            raise _fail(source, f"{where}.seed", "must be an integer >= 0")
        seeds = [first + i for i in range(trials)]
    practice = raw.get("practice", False)
    if not isinstance(practice, bool):
        raise _fail(source, f"{where}.practice", "must be true or false")
    seat = raw.get("seat", 0)
    if seat not in (0, 1) or isinstance(seat, bool):
        raise _fail(source, f"{where}.seat", "must be 0 (bottom herder) or 1 (top)")
    return Block(name, partner, config, tuple(seeds), practice, seat)


def parse_protocol(data: dict[str, Any], source: str,
                   check_partner: Callable[[str], None]) -> Protocol:
    """A validated Protocol from parsed TOML; ``check_partner`` raises ValueError for a
    partner name it does not know."""
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise _fail(source, "top level", f"unknown field(s) {', '.join(sorted(unknown))}; "
                    f"known: {', '.join(sorted(_TOP_KEYS))}")
    name = data.get("name")
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise _fail(source, "name", "required: letters, digits, - and _ (1–64)")
    order = data.get("order", "fixed")
    if order not in ("fixed", "counterbalanced"):
        raise _fail(source, "order", f"must be 'fixed' or 'counterbalanced', got {order!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise _fail(source, "description", "must be a string")
    raw_blocks = data.get("block")
    if not isinstance(raw_blocks, list) or not raw_blocks:
        raise _fail(source, "block", "at least one [[block]] is required")
    blocks = tuple(_block(b, f"block {i + 1}", source, check_partner)
                   for i, b in enumerate(raw_blocks))
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise _fail(source, "block", f"block names must differ, got {names}")
    return Protocol(name, blocks, order, description, source)


def load_protocol(path: str | Path, check_partner: Callable[[str], None]) -> Protocol:
    """Read and validate a protocol file; ProtocolError names the file and the field."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise ProtocolError(f"{p}: cannot read the protocol: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise ProtocolError(f"{p}: not UTF-8 text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProtocolError(f"{p}: not valid TOML: {err}") from None
    return parse_protocol(data, str(p), check_partner)


def quick_protocol(partner: str, trials: int, preset_name: str, seed: int,
                   check_partner: Callable[[str], None],
                   changes: dict[str, Any] | None = None) -> Protocol:
    """A one-block protocol: ``trials`` trials with ``partner`` (the start page's quick play)."""
    block: dict[str, Any] = {"name": "play", "partner": partner, "preset": preset_name,
                             "trials": trials, "seed": seed}
    if changes:
        block["set"] = changes
    return parse_protocol({"name": "quick", "block": [block]}, "quick play", check_partner)
