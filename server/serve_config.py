"""How ``herding serve`` runs: ``ServeConfig``, the one place its options and defaults are written.

Everything else takes them from here: the command line is built from its fields
(``add_arguments``: each field's flag, type, default and help, and ``--help`` shows the
default), a front hands each of its local workers its config as data (JSON in the worker's
environment, ``CONFIG_ENV``: ``to_json`` and ``from_json``), and the server's state
(``server.coplay.ServerOptions``) and its sessions' settings (``server.session
.SessionSettings``) default to its values. The token's fallback (``--token``, else
``$HERDING_TOKEN``, else a new random one) is ``ServeConfig.resolved_token``. A value out of
range raises ``herding.config.ConfigError``, whose message names the flag: the command line
prints it in one line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import secrets
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from herding.config import PRESETS, ConfigError
from server.clock import CLOCKS
from server.ids import WORKER_NAME

__all__ = ["CONFIG_ENV", "DEFAULTS", "TOKEN_ENV", "ServeConfig", "add_arguments", "new_token"]

CONFIG_ENV = "HERDING_SERVE_CONFIG"
"""The environment variable through which a front hands a local worker its ``ServeConfig``
(JSON; the environment, unlike a command line, is not shown to other users)."""
TOKEN_ENV = "HERDING_TOKEN"
"""The environment variable that gives the experimenter's token when ``--token`` does not."""


def new_token() -> str:
    """A new random experimenter's token (24 URL-safe characters, 144 bits)."""
    return secrets.token_urlsafe(18)


def _option(default: Any, help: str, *, flag: str = "", metavar: str | None = None,
            choices: Sequence[str] | None = None, shown: str = "") -> Any:
    """A field of ``ServeConfig`` with its command-line option: ``help`` (with units; the
    default is added), ``flag`` (default ``--`` and the field's name with dashes), ``shown``
    (how the default reads in the help, when not its value)."""
    return field(default=default, metadata={"help": help, "flag": flag, "metavar": metavar,
                                            "choices": choices, "shown": shown})


@dataclass(frozen=True)
class ServeConfig:
    """The options of ``herding serve``, each with its default, its flag and its help."""

    host: str = _option("127.0.0.1", "interface to listen on (127.0.0.1: this machine only)")
    port: int = _option(8000, "port (0: a free one, printed)")
    partner: str = _option(
        "ts", "quick play's default partner: {partners}, a model .zip, or human (a second "
        "person joins by the code the first one's page shows)")
    trials: int = _option(3, "quick play's trials", metavar="N")
    preset: str = _option("paper", "quick play's task preset: " + ", ".join(sorted(PRESETS)))
    protocols: tuple[Path, ...] = _option(
        (), "an experiment protocol (TOML) to offer; repeatable. See "
        "server/protocols/example.toml", flag="--protocol", metavar="FILE", shown="none")
    recordings: Path = _option(Path("runs/recordings"),  # noqa: RUF009 (a field; a Path is
                               "folder for the recordings", metavar="FOLDER")  # immutable)
    countdown_s: float = _option(
        3.0, "seconds the start layout is shown before a trial runs", flag="--countdown",
        metavar="SECONDS")
    max_trials: int = _option(
        4, "trials that may run at once in each worker (0: no limit); participants beyond "
        "wait, told so. docs/operations.md's load table shows what one process keeps up with",
        metavar="N")
    grace_s: float = _option(
        10.0, "seconds a page that went away mid-trial (a reload, a network blip) has to come "
        "back before the trial is stopped", flag="--grace", metavar="SECONDS")
    clock: str = _option(
        "worker", "what ticks the live trials: worker, one clock for every trial of a "
        "worker, which waits once a tick and steps them all as one batch; trial, a clock per "
        "trial on its own thread (the default until 2026-12-21; measured side by side: "
        "docs/operations.md, Load)", choices=CLOCKS)
    unstarted_per_client: int = _option(
        4, "sessions not yet started that one client address may hold; raise it for a lab "
        "whose machines reach the server through one address", metavar="N")
    token: str | None = _option(
        None, "the experimenter's token for the live sessions, recordings and protocols",
        shown=f"${TOKEN_ENV}, else a new random one, printed")
    workers: int | None = _option(
        None, "worker processes on this machine, each with its own sessions and a core to run "
        "them (1: one process, no front; 0: only --remote workers). --max-trials is per "
        "worker", metavar="N", shown="the number of cores, or 0 with --remote")
    remote: tuple[str, ...] = _option(
        (), "a worker on another machine (herding serve --worker-name NAME there, same "
        "--token and recordings folder); repeatable. See docs/scale-out.md",
        metavar="NAME=http://HOST:PORT", shown="none")
    worker_name: str | None = _option(
        None, "run as the worker NAME of a server with several (a lower-case letter then up "
        "to 15 lower-case letters or digits; it leads its session ids): a host of a "
        "multi-host deployment", metavar="NAME", shown="none: a server alone, or a front")
    trusted_proxies: tuple[str, ...] = _option(
        (), "a reverse proxy or front in front of this server whose X-Forwarded-For (the "
        "client's address) is believed; repeatable. A worker or a server alone also believes "
        "127.0.0.1 (where a front is); a front believes only these", flag="--trusted-proxy",
        metavar="ADDRESS", shown="none")

    def __post_init__(self) -> None:
        _at_least("--port", self.port, 0)
        if self.port > 65535:
            raise ConfigError(f"--port must be at most 65535, got {self.port}")
        _at_least("--trials", self.trials, 1)
        if self.preset not in PRESETS:
            raise ConfigError(f"--preset: unknown preset {self.preset!r}; choose one of "
                              f"{', '.join(sorted(PRESETS))}")
        _at_least("--countdown", self.countdown_s, 0)
        _at_least("--max-trials", self.max_trials, 0)
        _at_least("--grace", self.grace_s, 0)
        if self.clock not in CLOCKS:
            raise ConfigError(f"--clock must be one of {', '.join(CLOCKS)}, not {self.clock!r}")
        _at_least("--unstarted-per-client", self.unstarted_per_client, 1)
        if self.workers is not None:
            _at_least("--workers", self.workers, 0)
            if self.workers == 0 and not self.remote:
                raise ConfigError("--workers 0 needs remote workers (--remote NAME=URL)")
        if self.worker_name is not None and not WORKER_NAME.fullmatch(self.worker_name):
            raise ConfigError(f"--worker-name: a worker name is a lower-case letter then up "
                              f"to 15 lower-case letters or digits, not {self.worker_name!r}")

    def local_workers(self) -> int:
        """The worker processes to start on this machine: ``workers``, else none beside
        remote workers, else one per core."""
        if self.workers is not None:
            return self.workers
        return 0 if self.remote else os.cpu_count() or 1

    def resolved_token(self) -> str:
        """The experimenter's token: ``token``, else ``$HERDING_TOKEN``, else a new one."""
        return self.token or os.environ.get(TOKEN_ENV) or new_token()

    def resolved(self) -> ServeConfig:
        """This config with its token (``resolved_token``): what its workers are handed."""
        return dataclasses.replace(self, token=self.resolved_token())

    def for_worker(self, name: str) -> ServeConfig:
        """The config a front hands its local worker ``name``: one process of that name,
        its protocol files by absolute path."""
        return dataclasses.replace(self, workers=1, remote=(), worker_name=name,
                                   protocols=tuple(p.resolve() for p in self.protocols))

    def to_json(self) -> str:
        """The config as JSON (paths as strings, tuples as lists); ``from_json`` reads it."""
        return json.dumps({f.name: _plain(getattr(self, f.name))
                           for f in dataclasses.fields(self)})

    @classmethod
    def from_json(cls, text: str) -> ServeConfig:
        """The config ``to_json`` wrote (ConfigError for a field it does not have, or a value
        of the wrong type)."""
        values = json.loads(text)
        if not isinstance(values, dict):
            raise ConfigError("a serve config is a JSON object")
        return cls.from_values(values)

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> ServeConfig:
        """A config from field values (a list for a repeatable field; None: the default)."""
        hints = _hints()
        unknown = set(values) - set(hints)
        if unknown:
            raise ConfigError(f"a serve config has no field {', '.join(sorted(unknown))}")
        return cls(**{name: _coerce(name, hints[name], value)
                      for name, value in values.items() if value is not None})

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ServeConfig:
        """The config the options ``add_arguments`` added were given."""
        return cls.from_values({f.name: getattr(args, f.name)
                                for f in dataclasses.fields(cls)})


def add_arguments(parser: argparse.ArgumentParser, partners: Sequence[str]) -> None:
    """Add an option for each field of ``ServeConfig`` to ``parser``: its flag, type and
    default, and its help with the default; ``partners``: the names the partner's help
    lists."""
    hints = _hints()
    for f in dataclasses.fields(ServeConfig):
        meta = f.metadata
        kind, repeat = _parts(hints[f.name])
        shown = meta["shown"] or str(f.default)
        text = meta["help"].format(partners=", ".join(partners))
        extra: dict[str, Any] = {"type": kind, "default": f.default}
        if repeat:  # given once for each value; none given: None, the field's default
            extra.update(action="append", default=None)
        if meta["choices"] is not None:
            extra["choices"] = list(meta["choices"])
        parser.add_argument(meta["flag"] or "--" + f.name.replace("_", "-"), dest=f.name,
                            metavar=meta["metavar"],
                            help=f"{text} (default {shown})".replace("%", "%%"), **extra)


def _at_least(flag: str, value: float, low: float) -> None:
    """ConfigError naming ``flag`` unless ``value`` is a number ``low`` or more."""
    if not (math.isfinite(value) and value >= low):
        raise ConfigError(f"{flag} must be {low:g} or more, got {value}")


def _hints() -> dict[str, Any]:
    """The type of each field of ``ServeConfig``, by name."""
    return typing.get_type_hints(ServeConfig)


def _parts(hint: Any) -> tuple[type, bool]:
    """A field's type ``hint`` as the type of one value and whether the field is repeatable
    (a tuple of them); ``X | None`` gives X."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple:
        return args[0], True
    if args:
        return next(a for a in args if a is not type(None)), False
    return hint, False


def _coerce(name: str, hint: Any, value: Any) -> Any:
    """``value`` (from JSON or argparse) as the field ``name``'s type (ConfigError if not)."""
    kind, repeat = _parts(hint)
    if not repeat:
        return _one(name, kind, value)
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"serve config field {name}: expected a list, got {value!r}")
    return tuple(_one(name, kind, v) for v in value)


def _one(name: str, kind: type, value: Any) -> Any:
    """One value of the field ``name`` as ``kind`` (ConfigError if it is not one)."""
    wanted = {str: (str,), Path: (str, Path), int: (int,), float: (int, float)}[kind]
    if isinstance(value, bool) or not isinstance(value, wanted):
        raise ConfigError(f"serve config field {name}: expected {kind.__name__}, got "
                          f"{value!r}")
    return kind(value)


def _plain(value: Any) -> Any:
    """A field's value as JSON holds it."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return str(value) if isinstance(value, Path) else value


DEFAULTS = ServeConfig()
"""Every default of ``herding serve``, for code that takes one (``ServerOptions``)."""
