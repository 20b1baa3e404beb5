"""The ``herding`` command line: one parser over every package's subcommands.

    herding presets    list the task presets and their values              (herding.commands)
    herding calibrate  replay human trials against simulated targets → calibration.json
    herding eval       bot-vs-bot trials of one or more pairs → table, summary.json, boxplot
    herding eval --sweep   the sensitivity study of success around the chosen values
    herding compare    agents against human experts: behaviour measures and their distances
    herding train      train a hybrid agent (ts or ad) with PPO → model zip and card
    herding reproduce  the paper's protocol: several agents per method → its table and Fig. 3
                                                                            (policies.commands)
    herding serve      the co-play server: a person in the browser herds with an agent or a person
    herding replay     play a recording back in the browser, or --check it against a re-run
                                                                              (server.commands)

It lives at the top of the import stack (``server`` may import ``herding`` and ``policies``;
neither imports it), so the layering needs no exemption. Run ``herding COMMAND --help`` for each
command's options; ``python -m server.cli`` is the same command.
"""

from __future__ import annotations

import argparse
import sys

from herding import commands as world_commands
from herding.errors import InputError
from policies import commands as policy_commands
from server import commands as server_commands

__all__ = ["USER_ERRORS", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``herding`` command."""
    parser = argparse.ArgumentParser(
        prog="herding",
        description="A testbed for human–AI herding (after Patil et al. 2021): evaluate herder "
        "models, compare them with human trials, train and ship the hybrid DRL agents, and "
        "run the co-play server. `herding COMMAND --help` for each command.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    policy_commands.register(sub)
    world_commands.register(sub)
    server_commands.register(sub)
    return parser


USER_ERRORS = (InputError, OSError)
"""What a command raises for its user's mistake, printed as one line: the project's error
(``herding.errors.InputError``, of which ``herding.config.ConfigError``,
``server.protocol.ProtocolError``, ``herding.record.RecordingError`` and the others are kinds)
or a file or port that cannot be used. Anything else (a plain ValueError, a TypeError, a
KeyError, ...) is a bug and shows its traceback."""


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``herding`` console command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except USER_ERRORS as err:
        print(f"herding {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"herding {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
