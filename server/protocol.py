"""Experiment protocols: which trials a participant plays, with whom, in what order.

A protocol is a TOML file (example: ``server/protocols/example.toml``)::

    name = "ts-vs-dpmp"                 # letters, digits, - and _
    description = "Free text shown to the experimenter."
    order = "counterbalanced"           # or "fixed" (default)
    devices = ["desktop", "phone"]      # (default ["desktop"]) what a study's visit admits:
                                        # "desktop" (a computer, a laptop included),
                                        # "tablet" (a touch screen, 600 px or more across
                                        # its short side), "phone" (a smaller touch screen);
                                        # another device is told so before the consent

    [[block]]
    name = "practice"
    partner = "dpmp"                    # a registered agent (herding serve --help lists
                                        # them), a model .zip, or human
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
    herder = 0                          # the participant drives herder 0 (bottom) or 1 (top)
                                        # (``seat``, its old name, still loads, with a warning)
    predict = false                     # (default false) the page draws the participant's own
                                        # herder where their held input is taking it, ahead
                                        # of the server's frames (docs/coplay.md); each
                                        # recording's meta says whether it was on

A protocol may also describe a participant's whole visit (``server/protocols/study.toml``)::

    consent = "consent.md"              # Markdown or HTML, beside the protocol file
    instructions = ["instructions-1.md", "instructions-2.md"]   # one page each; pictures allowed
    debrief = "debrief.md"
    completion_code = "C1A2B3C4"        # shown at the end (or "per-participant": each gets
                                        # a code of their own, kept in their visit record) ...
    redirect = "https://app.prolific.com/submissions/complete?cc=C1A2B3C4"   # ... and/or gone to
    interrupted = "skip"                # a trial whose participant stayed away longer than the
                                        # grace period: "skip" it, or "repeat" it (same seed)
    max_interrupted = 2                 # (default 2) one more such trial ends the visit, with
                                        # no completion code; 0: the first one does
    max_rtt_ms = 150                    # (default: none, no check) before the consent, the
                                        # visit page measures the round trip to the server
                                        # for about 5 s; a median over this, ms, turns the
                                        # participant away (told why, and to return the study)
    pair_wait_s = 300                   # (default 300) a block with partner = "human": how
                                        # long a participant waits there for another one, s
    pair_timeout = "skip"               # then: "skip" the block (and its questions) and go
                                        # on, or "end" the visit there (debrief and code)

    [[block.question]]                  # asked after the block it follows
    id = "humanlike"
    text = "My partner felt human-like."
    kind = "likert"                     # 1 .. points, with labels low and high
    points = 7                          # (default 7)
    low = "Strongly disagree"
    high = "Strongly agree"

    [[block.question]]
    id = "comments"
    text = "Anything else about your partner?"
    kind = "text"                       # free text, at most 2000 characters
    required = false

A completion code is shown (and the redirect offered) only once every trial of the
participant's plan was played, an interrupted one counting as the protocol says: skipped, or
played again; a visit with more than ``max_interrupted`` interrupted trials ends without it.

``order = "counterbalanced"`` rotates the non-practice blocks by a balanced Latin square over
participants: the n-th participant (counted from 0, in order of first arrival) gets row
n mod m, with m the number of blocks when it is even and twice it when it is odd (the square
and its mirror), so each block appears in each position equally often and each block follows
each other block equally often.

``load_protocol`` validates everything (unknown keys and types, by pydantic models of the file;
then presets, task fields, partner names, seed counts) and raises ``ProtocolError`` naming the
file and the field.
"""

from __future__ import annotations

import html
import re
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from herding.config import PRESETS, ConfigError, TaskConfig, preset
from herding.errors import InputError

__all__ = [
    "DEVICES",
    "MAX_INTERRUPTED",
    "PAIR_WAIT_S",
    "PER_PARTICIPANT",
    "Block",
    "Protocol",
    "ProtocolError",
    "Question",
    "TrialPlan",
    "Visit",
    "latin_square_row",
    "load_protocol",
    "quick_protocol",
]

NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
"""Protocol, block and participant names: letters, digits, - and _, 1 to 64 characters."""
MAX_TRIALS = 1000
"""The most trials a block may hold."""
MAX_ANSWER_CHARS = 2000
"""The longest free-text answer, characters."""
PICTURES = (".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp")
"""The picture files a study's pages may show (beside the protocol file)."""
Device = Literal["desktop", "tablet", "phone"]
DEVICES: tuple[Device, ...] = ("desktop", "tablet", "phone")
"""The kinds of device a protocol may admit (``devices``), as the visit page tells them apart
(web/visit.html): a touch screen (a coarse pointer, or touch and no fine pointer) is a phone
under 600 CSS px across its short side and a tablet otherwise; anything else a desktop."""
PER_PARTICIPANT = "per-participant"
"""``completion_code = "per-participant"``: each participant gets a code of their own (10
random hex digits, kept in their visit record), instead of one code for everyone."""
MAX_INTERRUPTED = 2
"""The default ``max_interrupted``: interrupted trials a visit may have; one more ends it
without the completion code."""
PAIR_WAIT_S = 300.0
"""The default ``pair_wait_s``: how long a participant waits for a partner, s."""


class ProtocolError(InputError):
    """A protocol file is invalid; the message names the file and the field."""


@dataclass(frozen=True)
class Question:
    """One question of a questionnaire: a Likert item (1 .. points) or free text."""

    id: str
    text: str
    kind: Literal["likert", "text"]
    points: int = 7
    low: str = ""
    high: str = ""
    required: bool = True

    def check(self, value: Any) -> int | str | None:
        """The answer, validated (ValueError saying why in plain words); None if skipped."""
        if value is None or value == "":
            if self.required:
                raise InputError(f"please answer: {self.text}")
            return None
        if self.kind == "likert":
            if isinstance(value, bool) or not isinstance(value, int) \
                    or not 1 <= value <= self.points:
                raise InputError(f"choose one of 1 to {self.points} for: {self.text}")
            return value
        if not isinstance(value, str) or len(value) > MAX_ANSWER_CHARS:
            raise InputError(f"at most {MAX_ANSWER_CHARS} characters for: {self.text}")
        return value


@dataclass(frozen=True)
class Block:
    """Consecutive trials with one partner on one task."""

    name: str
    partner: str
    config: TaskConfig
    seeds: tuple[int, ...]
    practice: bool = False
    herder: int = 0
    """The herder the participant (person 0) drives: 0 (bottom) or 1 (top)."""
    questions: tuple[Question, ...] = ()
    """Asked after the block (a study's visit only)."""
    predict: bool = False
    """The page draws the person's own herder from their held input between the server's
    frames (``web/play.js``, docs/coplay.md)."""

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
                "practice": self.block.practice, "herder": self.block.herder}


@dataclass(frozen=True)
class Visit:
    """What a study shows around its trials: pages as HTML (rendered from Markdown where
    the file was Markdown), the ending, and what an interrupted trial does."""

    consent: str | None = None
    instructions: tuple[str, ...] = ()
    debrief: str | None = None
    completion_code: str | None = None
    redirect: str | None = None
    interrupted: Literal["repeat", "skip"] = "skip"
    max_interrupted: int = MAX_INTERRUPTED
    """Trials stopped because the participant stayed away that a visit may have; one more
    ends it without the completion code."""
    folder: Path | None = None
    """The protocol file's folder: the pages' pictures are served from it."""
    files: tuple[str, ...] = ()
    """The page files as named in the protocol (exported with the study's data)."""
    max_rtt_ms: float | None = None
    """The slowest median round trip to the server, ms, a visit's connection check (before
    its consent) lets through; None: no check."""
    pair_wait_s: float = PAIR_WAIT_S
    """How long a participant waits at a human–human block for a partner, s
    (``server.pairs``)."""
    pair_timeout: Literal["end", "skip"] = "skip"
    """What a participant who waited ``pair_wait_s`` in vain does: skip the block (and its
    questions) and go on, or end the visit there (its debrief, then its completion)."""


@dataclass(frozen=True)
class Protocol:
    """A validated experiment protocol."""

    name: str
    blocks: tuple[Block, ...]
    order: str = "fixed"
    description: str = ""
    source: str = ""
    """Where it was read from (a file path), for messages and recordings."""
    visit: Visit = field(default_factory=Visit)
    devices: tuple[Device, ...] = ("desktop",)
    """The kinds of device a study's visit admits (``DEVICES``)."""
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
        raise InputError("a Latin square needs at least one condition")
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


_Name = Annotated[str, Field(pattern=NAME_PATTERN.pattern)]
_Text = Annotated[str, Field(min_length=1, max_length=500)]


class QuestionTable(BaseModel):
    """A ``[[block.question]]`` table."""

    model_config = ConfigDict(extra="forbid", strict=True)

    id: _Name
    text: _Text
    kind: Literal["likert", "text"]
    points: Annotated[int, Field(ge=2, le=11)] = 7
    low: Annotated[str, Field(max_length=100)] = ""
    high: Annotated[str, Field(max_length=100)] = ""
    required: bool = True


class BlockTable(BaseModel):
    """A ``[[block]]`` table as the file gives it (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: _Name
    partner: str
    preset: str = "paper"
    trials: Annotated[int, Field(ge=1, le=MAX_TRIALS)] | None = None
    practice: bool = False
    seed: Annotated[int, Field(ge=0, lt=2**62)] | None = None
    seeds: Annotated[list[Annotated[int, Field(ge=0, lt=2**63)]], Field(min_length=1)] | None \
        = None
    set: dict[str, Any] = Field(default_factory=dict)
    herder: Literal[0, 1] = 0
    seat: Literal[0, 1] | None = None
    """The old name of ``herder`` (files written before it was renamed still load)."""
    predict: bool = False
    question: list[QuestionTable] = Field(default_factory=list)


_Page = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+\.(md|html)$")]


class ProtocolTable(BaseModel):
    """A protocol file's top level."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: _Name
    description: str = ""
    order: Literal["fixed", "counterbalanced"] = "fixed"
    devices: Annotated[list[Device], Field(min_length=1)] = Field(
        default_factory=lambda: ["desktop"])
    consent: _Page | None = None
    instructions: list[_Page] = Field(default_factory=list)
    debrief: _Page | None = None
    completion_code: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")] | None = None
    redirect: Annotated[str, Field(pattern=r"^https://[^\s<>\"']+$", max_length=2000)] | None \
        = None
    interrupted: Literal["repeat", "skip"] = "skip"
    max_interrupted: Annotated[int, Field(ge=0, le=MAX_TRIALS)] = MAX_INTERRUPTED
    max_rtt_ms: Annotated[float, Field(gt=0, le=10_000, allow_inf_nan=False)] | None = None
    pair_wait_s: Annotated[float, Field(ge=1, le=3600, allow_inf_nan=False)] = PAIR_WAIT_S
    pair_timeout: Literal["end", "skip"] = "skip"
    block: Annotated[list[BlockTable], Field(min_length=1)]


def _fail(source: str, where: str, message: str) -> ProtocolError:
    return ProtocolError(f"{source}: {where}: {message}")


def _first_fault(err: ValidationError, data: dict[str, Any], source: str) -> ProtocolError:
    """The first fault pydantic found, naming the file and the field (a block by its name
    where it has a valid one, else by its number)."""
    e = err.errors()[0]
    loc = list(e["loc"])
    where = [str(x) for x in loc]
    model: type[BaseModel] = ProtocolTable
    if loc[:1] == ["block"] and len(loc) > 1 and isinstance(loc[1], int):
        raw = data["block"][loc[1]]
        name = raw.get("name") if isinstance(raw, dict) else None
        label = f"block {name!r}" if isinstance(name, str) and NAME_PATTERN.match(name) \
            else f"block {loc[1] + 1}"
        where = [label, *where[2:]]
        model = BlockTable
    if len(loc) > 3 and loc[2] == "question" and isinstance(loc[3], int):
        where = [where[0], f"question {loc[3] + 1}", *where[4:]]
        model = QuestionTable
    if e["type"] == "extra_forbidden":
        known = ", ".join(sorted(model.model_fields))
        return _fail(source, ".".join(where[:-1]) or "top level",
                     f"unknown field(s) {where[-1]}; known: {known}")
    if loc == ["block"] and e["type"] in ("missing", "too_short"):
        message = "at least one [[block]] is required"
    elif e["type"] == "missing":
        message = "required"
    else:
        message = f"{e['msg']} (got {e['input']!r})"
    return _fail(source, ".".join(where), message)


def _block(raw: BlockTable, source: str, check_partner: Callable[[str], None]) -> Block:
    """One block, its partner, preset, task and seeds checked."""
    where = f"block {raw.name!r}"
    try:
        check_partner(raw.partner)
    except ValueError as err:
        raise _fail(source, f"{where}.partner", str(err)) from None
    if raw.preset not in PRESETS:
        raise _fail(source, f"{where}.preset", f"unknown preset {raw.preset!r}; choose one of "
                    f"{', '.join(sorted(PRESETS))}")
    try:
        config = preset(raw.preset, **raw.set)
    except (ConfigError, TypeError) as err:
        raise _fail(source, f"{where}.set", str(err)) from None
    if raw.seeds is not None and raw.seed is not None:
        raise _fail(source, where, "give seed (the first) or seeds (a list), not both")
    if raw.seeds is not None:
        if raw.trials is not None and raw.trials != len(raw.seeds):
            raise _fail(source, f"{where}.trials", f"is {raw.trials} but {len(raw.seeds)} seeds "
                        "are listed")
        seeds = raw.seeds
    elif raw.trials is None:
        raise _fail(source, f"{where}.trials", f"required: an integer 1 .. {MAX_TRIALS}")
    else:
        first = raw.seed or 0
        seeds = [first + i for i in range(raw.trials)]
    herder = raw.herder
    if raw.seat is not None:
        if "herder" in raw.model_fields_set:
            raise _fail(source, f"{where}.seat", "the old name of herder: give herder only")
        warnings.warn(f"{source}: {where}: the key 'seat' is now called 'herder' (which herder "
                      f"the participant drives); write herder = {raw.seat}", FutureWarning,
                      stacklevel=2)
        herder = raw.seat
    ids = [q.id for q in raw.question]
    if len(set(ids)) != len(ids):
        raise _fail(source, f"{where}.question", f"question ids must differ, got {ids}")
    questions = tuple(Question(q.id, q.text, q.kind, q.points, q.low, q.high, q.required)
                      for q in raw.question)
    return Block(raw.name, raw.partner, config, tuple(seeds), raw.practice, herder, questions,
                 raw.predict)


def render_page(path: Path) -> str:
    """A page file as HTML: Markdown rendered, HTML as it is (the experimenter wrote it)."""
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".md":
        import markdown

        return markdown.markdown(text, extensions=["extra"], output_format="html")
    return text


def _visit(raw: ProtocolTable, source: str) -> Visit:
    """The visit's pages read from beside the protocol file, each checked."""
    folder = Path(source).resolve().parent

    def page(name: str, field_name: str) -> str:
        try:
            return render_page(folder / name)
        except (OSError, UnicodeDecodeError) as err:
            reason = getattr(err, "strerror", None) or "not readable UTF-8 text"
            raise _fail(source, field_name, f"cannot read {folder / name}: {reason}") from None

    consent = page(raw.consent, "consent") if raw.consent else None
    pages = tuple(page(n, f"instructions[{i}]") for i, n in enumerate(raw.instructions))
    debrief = page(raw.debrief, "debrief") if raw.debrief else None
    for text, where in [(consent, "consent"), *((p, "instructions") for p in pages),
                        (debrief, "debrief")]:
        for picture in re.findall(r'<img[^>]*\ssrc="([^"]+)"', text or ""):
            ok = re.fullmatch(r"[A-Za-z0-9_.-]+", picture) and \
                picture.lower().endswith(PICTURES) and (folder / picture).is_file()
            if not ok:
                raise _fail(source, where, f"picture {html.unescape(picture)!r} must be a "
                            f"{'/'.join(PICTURES)} file beside the protocol")
    def served(text: str | None) -> str | None:  # the pictures as the study serves them
        return None if text is None else re.sub(
            r'(<img[^>]*\ssrc=")([^"]+)"', rf'\1/study/{raw.name}/files/\2"', text)

    consent, debrief = served(consent), served(debrief)
    pages = tuple(served(p) or "" for p in pages)
    files = tuple(n for n in (raw.consent, *raw.instructions, raw.debrief) if n)
    return Visit(consent, pages, debrief, raw.completion_code, raw.redirect, raw.interrupted,
                 raw.max_interrupted, folder, files, raw.max_rtt_ms,
                 pair_wait_s=raw.pair_wait_s, pair_timeout=raw.pair_timeout)


def parse_protocol(data: dict[str, Any], source: str,
                   check_partner: Callable[[str], None]) -> Protocol:
    """A validated Protocol from parsed TOML; ``check_partner`` raises ValueError for a
    partner name it does not know. ProtocolError names ``source`` and the field."""
    try:
        raw = ProtocolTable.model_validate(data)
    except ValidationError as err:
        raise _first_fault(err, data, source) from None
    blocks = tuple(_block(b, source, check_partner) for b in raw.block)
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise _fail(source, "block", f"block names must differ, got {names}")
    if len(set(raw.devices)) != len(raw.devices):
        raise _fail(source, "devices", f"each device at most once, got {raw.devices}")
    return Protocol(raw.name, blocks, raw.order, raw.description, source, _visit(raw, source),
                    tuple(raw.devices))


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


def check_pairings(protocol: Protocol, make_partner: Callable[[str], Any]) -> None:
    """Every agent partner of every block set up on its block's task, as a trial would
    (observation size, target count); ProtocolError names the file and the block."""
    from herding.world import reset

    for block in protocol.blocks:
        if block.partner == "human":
            continue
        agent = make_partner(block.partner)
        world = reset(block.config, [block.seeds[0]])
        try:
            agent.reset(world, block.config, 1 - block.herder)
        except Exception as err:  # each kind of agent says what does not fit in its own way
            raise _fail(protocol.source, f"block {block.name!r}", f"partner {block.partner!r} "
                        f"cannot play this block's task ({block.config.n_targets} targets): "
                        f"{err}") from None
