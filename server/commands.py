"""The server's ``herding`` subcommands: serve (the co-play server) and replay.

fastapi, viser, uvicorn and the agents are imported inside the handlers, so that the
headless commands and ``herding --help`` neither wait for them nor need the serve extras.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from herding.config import ConfigError
from server.serve_config import CONFIG_ENV, DEFAULTS, ServeConfig, add_arguments

if TYPE_CHECKING:
    from server.protocol import Protocol

__all__ = ["register", "serve_config"]


def _partner_tools() -> tuple[Callable[[str], None], Callable[[str], Any], list[str]]:
    """check(name), make(name) and the offered names (the registry's and human), for the
    server's partners."""
    from policies import registry

    def check(name: str) -> None:
        if name == "human":
            return
        if registry.is_model_path(name):
            if not Path(name).is_file():
                raise ConfigError(f"no model file {name}")
            return
        if name not in registry.REGISTRY:
            raise ConfigError(f"unknown partner {name!r}; choose one of human, "
                              f"{', '.join(registry.names())}, or a path to a model .zip")

    def make(name: str) -> Any:
        controller = registry.make(name)
        if "torch" in sys.modules:
            import torch

            torch.set_num_threads(1)  # decisions are tiny; extra threads only add jitter
        return controller

    return check, make, [*registry.names(), "human"]


def _serve_logging(name: str = "") -> None:
    """Log lines with the time, the process's name (a worker's, or "front") and the level."""
    import logging

    who = f" {name}" if name else ""
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s{who} %(levelname)s %(message)s",
                        datefmt="%H:%M:%S")


def serve_config(args: argparse.Namespace) -> ServeConfig:
    """The ``ServeConfig`` ``herding serve`` was given, its token resolved: its options, or
    (``--config-env``, a local worker) the one its front handed it in ``$HERDING_SERVE_CONFIG``."""
    if args.config_env:
        if CONFIG_ENV not in os.environ:
            raise ConfigError(f"--config-env: ${CONFIG_ENV} is not set (a front sets it for "
                              "each of its workers)")
        return ServeConfig.from_json(os.environ[CONFIG_ENV]).resolved()
    return ServeConfig.from_args(args).resolved()


def _cmd_serve(args: argparse.Namespace) -> int:
    config = serve_config(args)
    if config.worker_name is None and (config.local_workers() > 1 or config.remote):
        return _serve_front(config)
    return _serve_one(config, args.listen_fd, args.parent_pid, args.handoff_fd)


def _load_protocols(config: ServeConfig, check: Callable[[str], None]) -> list[Protocol]:
    """The protocols ``config`` names, read and checked (ConfigError for a bad one)."""
    from server.protocol import load_protocol

    protocols = [load_protocol(path, check) for path in config.protocols]
    names = [p.name for p in protocols]
    if len(set(names)) != len(names):
        raise ConfigError(f"two protocols share a name: {names}")
    return protocols


def _banner(config: ServeConfig, protocols: int) -> str:
    """What the server says it serves when it starts."""
    return (f"quick play with {config.partner} ({config.trials} trials, {config.preset}); "
            f"{protocols} protocol(s); recordings in {config.recordings}/")


def _serve_front(config: ServeConfig) -> int:
    """``herding serve`` with several workers: the front and its workers (``server.workers``)."""
    from server.workers import parse_remote, run_front

    check, _, _ = _partner_tools()
    check(config.partner)
    workers = config.local_workers()
    # the workers check the pairings; the files are read now
    for protocol in _load_protocols(config, check):
        if protocol.needs_second_person:  # each worker pairs the visits it holds
            print(f"warning: study {protocol.name} has a human–human block: each of the "
                  f"{workers + len(config.remote)} workers pairs only the participants whose "
                  "visits it holds (a hash of their id), so fewer pairs form; serve it with "
                  "--workers 1 (docs/study.md, Pairs of people)", file=sys.stderr)
    _serve_logging("front")
    return run_front(
        config, [parse_remote(r) for r in config.remote],
        banner=f"herding co-play: {workers} local and {len(config.remote)} remote workers; "
        + _banner(config, len(config.protocols)),
        experimenter=f"experimenter?token={config.token}", open_path=f"?token={config.token}")


def _serve_one(config: ServeConfig, listen_fd: int | None, parent_pid: int | None,
               handoff_fd: int | None = None) -> int:
    """``herding serve`` in one process: a server alone, or one worker of several (on the
    socket ``listen_fd`` its front ``parent_pid`` made, taking the websockets it hands over
    on ``handoff_fd``, for a local one)."""
    from server.app import ServerOptions, create_app
    from server.protocol import check_pairings, quick_protocol
    from server.run import serve

    check, make, offered = _partner_tools()
    check(config.partner)
    protocols = _load_protocols(config, check)
    print(f"loading the {config.partner} partner ...", flush=True)
    # every agent on every task it will play: fail now, not when a participant arrives
    check_pairings(quick_protocol(config.partner, config.trials, config.preset, 0, check), make)
    for p in protocols:
        check_pairings(p, make)
    _serve_logging(config.worker_name or "")
    options = ServerOptions.serving(config, check, make, offered, protocols, parent_pid)
    app = create_app(options)
    sock = handoff = None
    if listen_fd is not None:  # a local worker: the front's sockets, and its lifetime
        import socket

        sock = socket.socket(fileno=listen_fd)
        if handoff_fd is not None:
            handoff = socket.socket(fileno=handoff_fd)
        _exit_with(parent_pid)
    banner = "herding co-play: " + _banner(config, len(protocols))
    if config.worker_name:
        banner = f"worker {config.worker_name}: {banner}"
    serve(app, config.host, config.port, banner=None if sock else banner,
          experimenter=f"experimenter?token={options.token}",
          open_path=f"?token={options.token}", sock=sock,
          trusted_proxies=config.trusted_proxies, handoff=handoff)
    return 0


def _exit_with(parent: int | None) -> None:
    """End this process at once when the process ``parent`` (the front that started it) has
    gone without stopping it: the server died, so its trials are cut off, as in a crash, and
    recovered when it starts again (and the worker's lock is free for its successor)."""
    if parent is None:
        return
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        try:  # the front's end of stderr may have gone with it
            print("the front of this worker has gone: stopping", file=sys.stderr, flush=True)
        finally:
            os._exit(70)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _cmd_proxy_config(args: argparse.Namespace) -> int:
    from herding.files import atomic_write
    from server.proxyconf import nginx_server, nginx_standalone, parse_upstream

    text = nginx_server(parse_upstream(args.hub, named=False),
                        [parse_upstream(w) for w in args.worker], args.listen, args.server_name,
                        args.cert.resolve(), args.key.resolve())
    if args.standalone is not None:
        for kind in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"):
            (args.standalone / kind).mkdir(parents=True, exist_ok=True)
        text = nginx_standalone(text, args.standalone)
    if args.out is None:
        print(text, end="")
    else:
        atomic_write(args.out, text.encode())
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from herding.record import read_trial

    trial = read_trial(args.file)
    if args.check or args.strict:
        return _check_recording(args.file, trial, strict=args.strict or trial.commands is None)
    from server.app import ServerOptions, create_app
    from server.replay import ReplaySession
    from server.run import serve

    check, make, offered = _partner_tools()
    _serve_logging()
    with tempfile.TemporaryDirectory() as scratch:
        app = create_app(ServerOptions(recordings=Path(scratch), check_partner=check,
                                       make_partner=make, partners=offered))
        if args.host not in ("127.0.0.1", "localhost", "::1"):
            print("note: the replay page is open to anyone who can reach the server",
                  file=sys.stderr)
        coplay = app.state.coplay
        session = ReplaySession(trial, Path(args.file).name)
        coplay.sessions[session.id] = session
        coplay.front = session.id
        serve(app, args.host, args.port, banner=f"herding replay: {args.file} "
              f"({trial.frames} frames, outcome {trial.outcome.get('ended', trial.outcome)})")
    return 0


def _check_recording(name: str, trial: Any, strict: bool) -> int:
    """``herding replay --check`` (or ``--strict``): print the result as JSON and a line that
    says it in words; 0 when it passes, 1 when not."""
    from policies.registry import make_described
    from server.replay import compare_frames, rerun, verify

    if strict:
        if trial.commands is None:
            print(f"note: {name} holds no commands (not a live trial): checked by a "
                  "closed-loop re-run", file=sys.stderr)
        result = compare_frames(trial, rerun(trial, make_described))
        print(json.dumps(result, indent=1))
        if result["identical"]:
            print(f"{name}: the closed-loop re-run gives the same {trial.frames} frames, bit "
                  "for bit")
            return 0
        print(f"{name}: the closed-loop re-run differs from frame "
              f"{result['first_difference']} (largest gap {result['max_difference_m']:.3g} m)"
              + ("; it is bit for bit only on the platform that recorded it, and this one "
                 "differs: use --check" if _platform_note(trial) else ""), file=sys.stderr)
        return 1
    from policies.netmath import describe_platform

    result = verify(trial, make_described, describe_platform())
    print(json.dumps(result, indent=1))
    _platform_note(trial, result["platform_differs"])
    world = result["world"]
    if world["identical"]:
        print(f"{name}: the world re-run from the recorded commands gives the same "
              f"{trial.frames} frames, bit for bit")
    else:
        print(f"{name}: the world re-run from the recorded commands differs from frame "
              f"{world['first_difference']} (largest gap {world['max_difference_m']:.3g} m)",
              file=sys.stderr)
    for d in result["decisions"]:
        where = f"herder {d['herder']} ({d['driver']})"
        if d["passes"]:
            print(f"{name}: {where} re-decides every command within {result['tolerance']:g} "
                  f"of its range (largest difference {d['max_difference']:.3g} m/s)")
        else:
            print(f"{name}: {where} differs beyond the tolerance at {d['over_tolerance']} of "
                  f"{d['frames']} frames, first at frame {d['first_over']} (largest "
                  f"{d['max_difference']:.3g} m/s)", file=sys.stderr)
    return 0 if result["passes"] else 1


def _platform_note(trial: Any, differ: list[str] | None = None) -> bool:
    """Say on stderr which parts of the platform differ from the recording's; True if any."""
    recorded = trial.meta.get("platform")
    if recorded is None:
        print("note: the recording does not say which platform made it (recorded before "
              "issue 19)", file=sys.stderr)
        return False
    if differ is None:
        from herding.machine import differences
        from policies.netmath import describe_platform

        differ = differences(recorded, describe_platform())
    if differ:
        print(f"note: recorded on another platform (differs in {', '.join(differ)}): the "
              f"recording says {json.dumps({k: recorded.get(k) for k in differ})}",
              file=sys.stderr)
    return bool(differ)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add serve and replay to the ``herding`` command's subparsers ``sub``."""
    se = sub.add_parser(
        "serve", help="the co-play server: herd in the browser with an agent or a person",
        description="Start the co-play server (pages, input websocket, viser scene, recordings) "
        "on one port and print its URL: a quick-play page (an id, then Start). Each protocol "
        "(--protocol) is a study, reached by its study link /study/NAME?participant=ID (or "
        "Prolific's ?PROLIFIC_PID=...). Every agent is checked on every task it will play "
        "before the server starts. Every trial is recorded to RECORDINGS/PARTICIPANT/. The "
        "experimenter view is at "
        "/experimenter?token=TOKEN (the URL is printed). By default one worker process per "
        "core serves the sessions behind a front on that port (--workers; docs/scale-out.md "
        "has the multi-host deployment). The options and their defaults are "
        "server.serve_config.ServeConfig's.",
    )
    from policies.registry import names  # the partners as the registry has them

    add_arguments(se, names())  # every option and default: server.serve_config.ServeConfig
    se.add_argument("--config-env", action="store_true", help=argparse.SUPPRESS)
    se.add_argument("--listen-fd", type=int, help=argparse.SUPPRESS)
    se.add_argument("--handoff-fd", type=int, help=argparse.SUPPRESS)
    se.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    se.set_defaults(func=_cmd_serve)

    px = sub.add_parser(
        "proxy-config", help="write the nginx configuration of a multi-host deployment",
        description="Write an nginx configuration that terminates HTTPS and sends each "
        "session's pages, websockets and viser stream straight to the host that holds it "
        "(its worker NAME: herding serve --worker-name NAME there), and everything else to "
        "the hub (herding serve --workers 0 --remote NAME=URL ...). Give the hub and the "
        "hosts --trusted-proxy with nginx's address. See the README's scale-out section.")
    px.add_argument("--hub", required=True, metavar="http://HOST:PORT",
                    help="the hub, as nginx reaches it")
    px.add_argument("--worker", action="append", required=True, metavar="NAME=http://HOST:PORT",
                    help="a worker host, as nginx reaches it; repeatable")
    px.add_argument("--listen", default="443",
                    help="what nginx listens on for HTTPS: a port or ADDRESS:PORT (default 443)")
    px.add_argument("--server-name", default="_",
                    help="the site's host name (default _: any)")
    px.add_argument("--cert", required=True, type=Path, help="the TLS certificate (PEM)")
    px.add_argument("--key", required=True, type=Path, help="its private key (PEM)")
    px.add_argument("--standalone", type=Path, metavar="FOLDER",
                    help="write a whole nginx.conf that runs without root in the foreground, "
                    "its pid, logs and temporary files under FOLDER (nginx -p FOLDER -c FILE); "
                    "default: the http-level part, for /etc/nginx/conf.d/")
    px.add_argument("--out", type=Path, help="the file to write (default: print it)")
    px.set_defaults(func=_cmd_proxy_config)

    rl = sub.add_parser(
        "replay", help="play a recording back in the browser, or check it on this machine",
        description="Serve a page that plays the recorded trial in real time (Space plays and "
        "pauses). With --check, check the recording as any machine can: the world re-run from "
        "the recorded commands must give every frame bit for bit, and each driver (the "
        "person's recorded input events, the agent rebuilt from its description) must, fed "
        "the recorded states, command what was recorded within a tolerance of 1e-5 of the "
        "command's range; a driver beyond it is named with its first frame. With --strict, "
        "run the trial again closed loop from its config and seed, the drivers steering, and "
        "require every frame bit for bit: true on the platform that recorded it. Exit status "
        "1 when the check fails.",
    )
    rl.add_argument("file", help="a recording (.jsonl or .jsonl.gz)")
    rl.add_argument("--check", action="store_true", help="check the recording (the world from "
                    "its commands, the drivers' decisions); no server. A recording without "
                    "commands (not a live trial) is checked as by --strict")
    rl.add_argument("--strict", action="store_true", help="check by a closed-loop re-run, "
                    "bit for bit (the platform that recorded it); no server")
    rl.add_argument("--host", default=DEFAULTS.host, help=f"interface (default {DEFAULTS.host})")
    rl.add_argument("--port", type=int, default=DEFAULTS.port,
                    help=f"port (default {DEFAULTS.port})")
    rl.set_defaults(func=_cmd_replay)
