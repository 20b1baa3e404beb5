"""``herding serve``'s one configuration (``server.serve_config.ServeConfig``): its options and
defaults on the command line, the config a worker is handed, the token's fallback, and the
command line's errors (a user's mistake in one line, a bug with its traceback)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import pytest

from herding.config import ConfigError
from herding.errors import InputError
from herding.record import RecordingError
from policies.registry import names
from server import cli, commands, workers
from server.coplay import ServerOptions
from server.front import Worker
from server.protocol import ProtocolError
from server.serve_config import CONFIG_ENV, DEFAULTS, TOKEN_ENV, ServeConfig

OTHER = ServeConfig(host="0.0.0.0", port=9001, partner="dpmp", trials=5, preset="lab-2020",
                    protocols=(Path("a.toml"), Path("b.toml")), recordings=Path("rec"),
                    countdown_s=1.5, max_trials=2, grace_s=4.0, clock="trial",
                    unstarted_per_client=9, token="tok", workers=3,
                    remote=("h1=http://10.0.0.2:8000",), trusted_proxies=("10.0.0.9",))
"""A config with every field away from its default."""


def _serve_parser(command: str = "serve") -> argparse.ArgumentParser:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command]


def test_other_sets_every_field_but_the_worker_name():
    same = [f.name for f in dataclasses.fields(ServeConfig)
            if getattr(OTHER, f.name) == getattr(DEFAULTS, f.name)]
    assert same == ["worker_name"]


def test_every_default_is_in_the_help_of_its_option(monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # nothing wrapped
    options = [" ".join(block.split()) for block in
               _serve_parser().format_help().split("\n  --")]  # each option from its line
    for f in dataclasses.fields(ServeConfig):
        flag = f.metadata["flag"] or "--" + f.name.replace("_", "-")
        option = next(x for x in options if x.startswith(flag[2:] + " "))
        shown = f.metadata["shown"] or str(f.default)
        assert option.endswith(f"(default {shown})"), (f.name, option)


def test_the_options_parse_into_the_config_they_name():
    args = _serve_parser().parse_args(
        ["--host", "0.0.0.0", "--port", "9001", "--partner", "dpmp", "--trials", "5",
         "--preset", "lab-2020", "--protocol", "a.toml", "--protocol", "b.toml",
         "--recordings", "rec", "--countdown", "1.5", "--max-trials", "2", "--grace", "4",
         "--clock", "trial", "--unstarted-per-client", "9", "--token", "tok", "--workers", "3",
         "--remote", "h1=http://10.0.0.2:8000", "--trusted-proxy", "10.0.0.9"])
    assert ServeConfig.from_args(args) == OTHER
    assert ServeConfig.from_args(_serve_parser().parse_args([])) == DEFAULTS


def test_a_worker_is_handed_its_config_as_data_and_reads_back_an_equal_one(tmp_path,
                                                                          monkeypatch):
    started = {}

    class Popen:
        def __init__(self, argv, pass_fds, env):
            started.update(argv=argv, env=env)

    monkeypatch.setattr(workers.subprocess, "Popen", Popen)
    sock = workers.bind("127.0.0.1", 0)
    try:
        handed = OTHER.for_worker("w2")
        workers.LocalWorker(Worker("w2", "127.0.0.1", sock.getsockname()[1]), sock,
                            handed).start()
    finally:
        sock.close()
    argv, env = started["argv"], started["env"]
    assert argv[1:4] == ["-m", "server.cli", "serve"] and "tok" not in " ".join(argv)
    assert handed.worker_name == "w2" and handed.workers == 1 and handed.remote == ()
    assert handed.protocols == (Path("a.toml").resolve(), Path("b.toml").resolve())
    monkeypatch.setenv(CONFIG_ENV, env[CONFIG_ENV])
    args = cli.build_parser().parse_args(argv[3:])
    assert commands.serve_config(args) == handed
    assert ServeConfig.from_json(handed.to_json()) == handed
    assert json.loads(OTHER.to_json())["protocols"] == ["a.toml", "b.toml"]


def test_the_token_is_the_option_else_the_environment_else_a_new_one(monkeypatch):
    monkeypatch.setenv(TOKEN_ENV, "from-env")
    assert OTHER.resolved().token == "tok"
    assert DEFAULTS.resolved().token == "from-env"
    monkeypatch.delenv(TOKEN_ENV)
    first, second = DEFAULTS.resolved_token(), DEFAULTS.resolved_token()
    assert len(first) == 24 and first != second
    assert ServerOptions.serving(DEFAULTS, print, print, [], []).token not in ("", None)


def test_server_options_take_every_value_of_the_config():
    options = ServerOptions.serving(OTHER.for_worker("w1"), print, print, ["dpmp"], [], 7)
    assert (options.recordings, options.partner, options.trials, options.preset,
            options.countdown_s, options.max_trials, options.grace_s, options.token,
            options.unstarted_per_client, options.worker, options.front_pid,
            options.clock) == (Path("rec"), "dpmp", 5, "lab-2020", 1.5, 2, 4.0, "tok", 9, "w1",
                               7, "trial")
    alone = ServerOptions(recordings=Path("rec"), check_partner=print, make_partner=print)
    assert (alone.partner, alone.trials, alone.countdown_s, alone.max_trials, alone.grace_s,
            alone.unstarted_per_client, alone.clock) == (
        DEFAULTS.partner, DEFAULTS.trials, DEFAULTS.countdown_s, DEFAULTS.max_trials,
        DEFAULTS.grace_s, DEFAULTS.unstarted_per_client, DEFAULTS.clock)


def test_the_partners_offered_and_listed_are_the_registrys(monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")
    _, _, offered = commands._partner_tools()
    assert offered == [*names(), "human"]
    for command in ("serve", "eval"):
        assert ", ".join(names()) in _serve_parser(command).format_help()


@pytest.mark.parametrize(("args", "message"), [
    (["--port", "70000"], "--port must be at most 65535, got 70000"),
    (["--trials", "0"], "--trials must be 1 or more, got 0"),
    (["--countdown", "-1"], "--countdown must be 0 or more, got -1.0"),
    (["--grace", "nan"], "--grace must be 0 or more, got nan"),
    (["--max-trials", "-2"], "--max-trials must be 0 or more, got -2"),
    (["--unstarted-per-client", "0"], "--unstarted-per-client must be 1 or more, got 0"),
    (["--workers", "-1"], "--workers must be 0 or more, got -1"),
    (["--workers", "0"], "--workers 0 needs remote workers (--remote NAME=URL)"),
    (["--preset", "nope"], "--preset: unknown preset 'nope'; choose one of lab-2020, paper, "
     "pnas-exp1"),
])
def test_an_invalid_value_is_one_line_naming_its_option(tmp_path, capsys, args, message):
    assert cli.main(["serve", *args, "--recordings", str(tmp_path / "rec")]) == 2
    assert capsys.readouterr().err == f"herding serve: error: {message}\n"
    assert not (tmp_path / "rec").exists()


def test_a_worker_without_its_config_says_so(monkeypatch, capsys):
    monkeypatch.delenv(CONFIG_ENV, raising=False)
    assert cli.main(["serve", "--config-env"]) == 2
    assert capsys.readouterr().err == (f"herding serve: error: --config-env: ${CONFIG_ENV} is "
                                       "not set (a front sets it for each of its workers)\n")


@pytest.mark.parametrize(("text", "needle"), [
    ('{"port": "80"}', "port: expected int, got '80'"),
    ('{"remote": "h1=http://a:1"}', "remote: expected a list, got 'h1=http://a:1'"),
    ('{"trials": true}', "trials: expected int, got True"),
    ('{"colour": "red"}', "no field colour"),
    ("[1]", "a JSON object"),
])
def test_a_config_of_the_wrong_shape_is_refused(text, needle):
    with pytest.raises(ConfigError, match=needle):
        ServeConfig.from_json(text)


def test_a_bug_inside_serve_shows_its_traceback_not_a_usage_line(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise TypeError("a bug: an argument of the wrong type")

    monkeypatch.setattr(commands, "_load_protocols", broken)
    with pytest.raises(TypeError, match="a bug"):
        cli.main(["serve", "--workers", "1", "--partner", "dpmp", "--recordings",
                  str(tmp_path)])


def test_only_the_projects_own_errors_are_one_line_usage_errors(tmp_path, monkeypatch, capsys):
    """A plain ValueError (numpy's, a library's, a bug's) is not the user's: its traceback
    shows; the project's InputError (and its kinds, e.g. ConfigError) is one line, exit 2."""
    def bug(*args, **kwargs):
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setattr(commands, "_load_protocols", bug)
    with pytest.raises(ValueError, match="broadcast"):
        cli.main(["serve", "--workers", "1", "--partner", "dpmp", "--recordings",
                  str(tmp_path)])

    def mistake(*args, **kwargs):
        raise InputError("--protocol study.toml: no such block 'b3'")

    monkeypatch.setattr(commands, "_load_protocols", mistake)
    assert cli.main(["serve", "--workers", "1", "--partner", "dpmp", "--recordings",
                     str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == ("herding serve: error: --protocol study.toml: "
                                               "no such block 'b3'")
    assert issubclass(ConfigError, InputError) and issubclass(ProtocolError, InputError)
    assert issubclass(RecordingError, InputError)
