"""The ``herding`` command line: the one place that knows the world, the policies and the server.

    herding eval       bot-vs-bot trials of one or more pairs → table, summary.json, boxplot
    herding eval --sweep   the sensitivity study of success around the chosen values
    herding calibrate  replay human trials against simulated targets → calibration.json
    herding compare    agents against human experts: behaviour measures and their distances
    herding fit        fit a herder model to human trials by simulation → trained-style JSON
    herding train      train a hybrid agent (ts or ad) with PPO → model zip and card
    herding reproduce  the paper's protocol: several agents per method → its table and Fig. 3
    herding presets    list the task presets and their values
    herding serve      the co-play server: a person in the browser herds with an agent or a person
    herding replay     play a recording back in the browser, or --check it against a re-run

Run ``herding COMMAND --help`` for each command's options.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
import tempfile
from pathlib import Path
from typing import Any

from herding.config import PRESETS, ConfigError, TaskConfig, preset

__all__ = ["main"]


def _progress_bar(label: str):
    """A one-line progress printer for long work (stderr, only when it is a terminal)."""
    tty = sys.stderr.isatty()

    def show(done: int, total: int) -> None:
        if tty:
            width = 30
            fill = int(width * done / max(total, 1))
            end = "\n" if done >= total else ""
            print(f"\r{label} [{'#' * fill}{'.' * (width - fill)}] {done}/{total} frames",
                  end=end, file=sys.stderr, flush=True)

    return show


def _parse_value(text: str) -> Any:
    """'0.1' → 0.1, 'true' → True, 'centre' → 'centre'."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _assignments(items: list[str] | None, what: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise ConfigError(f"{what} {item!r}: expected NAME=VALUE")
        out[name.strip()] = _parse_value(value.strip())
    return out


def _write_json(path: Path, data: Any) -> None:
    """Write JSON atomically: a finished file or none."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def _task_config(args: argparse.Namespace) -> TaskConfig:
    return preset(args.preset, **_assignments(args.set, "--set"))


# ---------------------------------------------------------------------------------- eval
def _cmd_eval(args: argparse.Namespace) -> int:
    from policies import evaluate
    from policies.registry import is_model_path, make, names

    config = _task_config(args)
    params = _assignments(args.param, "--param")
    pairs = [tuple(p) for p in (args.pair or [["dpmp", "dpmp"]])]
    # Every name and parameter is checked before any work starts.
    for name in sorted({n for pair in pairs for n in pair}):
        if name not in names() and not is_model_path(name):
            raise ConfigError(f"--pair: unknown controller {name!r}; known: {', '.join(names())}"
                              ", or a path to a model .zip")
        try:
            make(name, **params)
        except TypeError:
            raise ConfigError(f"--param: controller {name!r} takes no parameters") from None
    if args.trials < 1:
        raise ConfigError(f"--trials={args.trials}: must be >= 1")
    if args.seed < 0:
        raise ConfigError(f"--seed={args.seed}: must be >= 0")
    seeds = list(range(args.seed, args.seed + args.trials))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"preset {args.preset}: {args.trials} trials per pair, seeds {seeds[0]}–{seeds[-1]}, "
          f"{config.n_targets} targets, {config.trial_length_s:g} s limit", file=sys.stderr)

    if args.sweep:
        if len(pairs) != 1:
            raise ConfigError("--sweep studies one pair: give a single --pair")
        rows = evaluate.sweep(
            pairs[0], config, seeds,
            progress=lambda what: print(f"  sweep: {what}", file=sys.stderr, flush=True),
        )
        print(evaluate.format_sweep(rows))
        _write_json(out / "sweep.json", {
            "pair": list(pairs[0]), "preset": args.preset, "config": config.to_dict(),
            "seeds": seeds, "rows": rows,
        })
        title = f"{' + '.join(pairs[0])}, {args.preset}, {args.trials} trials per value"
        evaluate.sweep_plot(rows, str(out / "sweep.png"), title)
        print(f"wrote {out / 'sweep.json'} and {out / 'sweep.png'}", file=sys.stderr)
        return 0

    results = []
    for pair in pairs:
        label = " + ".join(pair)
        r = evaluate.evaluate_pair(
            pair, config, seeds, (params, params), args.osc_window,
            progress=_progress_bar(label), keep_rollout=args.record,
        )
        results.append(r)
        if args.record:
            _save_recordings(r, out / "recordings")
    print(evaluate.format_table(results))
    data = evaluate.summary(results)
    data.update({"preset": args.preset, "osc_window_s": args.osc_window})
    _write_json(out / "summary.json", data)
    evaluate.boxplot(results, str(out / "completion_times.png"),
                     f"{args.preset}: {args.trials} trials per pair")
    print(f"wrote {out / 'summary.json'} and {out / 'completion_times.png'}", file=sys.stderr)
    return 0


def _save_recordings(result: Any, folder: Path) -> None:
    from herding.record import trial_from_rollout, write_trial

    folder.mkdir(parents=True, exist_ok=True)
    for i, seed in enumerate(result.seeds):
        trial = trial_from_rollout(result.rollout, i, result.drivers, {"source": "herding eval"})
        label = "_".join(Path(n).stem if n.endswith(".zip") else n for n in result.pair)
        write_trial(folder / f"{label}_seed{seed}.jsonl.gz", trial)
    print(f"wrote {len(result.seeds)} recordings to {folder}", file=sys.stderr)


# ---------------------------------------------------------------------------------- calibrate
def _cmd_calibrate(args: argparse.Namespace) -> int:
    from herding.calibration import calibrate, format_table
    from herding.humans import read_lab_dir

    folder = Path(args.humans)
    if not folder.is_dir():
        raise ConfigError(f"--humans {folder}: not a folder")
    trials = read_lab_dir(folder)
    if not trials:
        raise ConfigError(f"--humans {folder}: no *.json or *.json.gz trials found")
    print(f"replaying {len(trials)} human trials × {args.seeds_per_trial} seeds", file=sys.stderr)
    result = calibrate(trials, seeds_per_trial=args.seeds_per_trial, base_seed=args.seed)
    print(format_table(result))
    out = Path(args.out)
    _write_json(out / "calibration.json", result)
    print(f"wrote {out / 'calibration.json'}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- compare
def _cmd_compare(args: argparse.Namespace) -> int:
    from herding.humans import read_human_dir
    from policies import compare
    from policies.registry import is_model_path, make, names

    config = _task_config(args)
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    if not agents:
        raise ConfigError("--agents: name at least one agent, e.g. --agents dpmp,ts")
    for name in agents:
        if agents.count(name) > 1:
            raise ConfigError(f"--agents: {name!r} is named twice")
        if name not in names() and not is_model_path(name):
            raise ConfigError(f"--agents: unknown agent {name!r}; known: {', '.join(names())}, "
                              "or a path to a model .zip")
        make(name)  # a missing or mismatched model fails here, before any work
    for flag, value in (("--trials", args.trials), ("--bootstrap", args.bootstrap)):
        if value < 1:
            raise ConfigError(f"{flag}={value}: must be >= 1")
    if args.seed < 0:
        raise ConfigError(f"--seed={args.seed}: must be >= 0")
    folder = Path(args.humans)
    if not folder.is_dir():
        raise ConfigError(f"--humans {folder}: not a folder")
    humans = read_human_dir(folder)
    if not humans:
        raise ConfigError(f"--humans {folder}: no trials found (lab files *.json, *.json.gz or "
                          "recordings *.jsonl, *.jsonl.gz)")
    result = compare.compare(
        humans, agents, config, args.trials, args.seed, args.osc_window, args.bootstrap,
        preset=args.preset, log=lambda line: print(line, file=sys.stderr, flush=True),
        bar=_progress_bar,
    )
    text = compare.format_report(result.report)
    print(text)
    out = Path(args.out)
    _write_json(out / "compare.json", dict(result.report, humans_folder=str(folder)))
    (out / "compare.txt").write_text(text + "\n")
    compare.plot_distributions(result.groups, str(out / "distributions.png"),
                               f"{args.preset}: experts against {', '.join(agents)}")
    print(f"wrote {out / 'compare.json'}, {out / 'compare.txt'} and "
          f"{out / 'distributions.png'}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- train
def _cmd_train(args: argparse.Namespace) -> int:
    from policies.train import default_hyperparameters, override, train

    if args.steps < 1:
        raise ConfigError(f"--steps={args.steps}: must be >= 1")
    if args.seed < 0:
        raise ConfigError(f"--seed={args.seed}: must be >= 0")
    changes = _assignments(args.hp, "--hp")
    if args.envs is not None:
        changes["worlds"] = args.envs
    hp = override(default_hyperparameters(args.method), **changes)
    card = train(args.method, args.steps, args.seed, Path(args.out), hp, resume=args.resume,
                 progress_bar=sys.stderr.isatty())
    final = card["final_evaluation"]
    print(f"{args.method}: {card['steps']:,} steps in {card['wall_time_s']:.0f} s "
          f"({card['steps_per_s']:,.0f} steps/s); success on {final['trials']} held-out trials "
          f"{100 * final['success_rate']:.1f}%; model {Path(args.out) / (args.method + '.zip')}")
    return 0


# ---------------------------------------------------------------------------------- reproduce
def _cmd_reproduce(args: argparse.Namespace) -> int:
    from policies.reproduce import format_reproduce, reproduce

    table = reproduce(Path(args.out), seeds=args.seeds, steps=args.steps, keep=args.keep,
                      trials=args.trials, workers=args.workers,
                      hp_overrides=_assignments(args.hp, "--hp"))
    print(format_reproduce(table))
    print(f"wrote {Path(args.out) / 'table.json'} and the Fig. 3 boxplots", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- presets
def _cmd_presets(args: argparse.Namespace) -> int:
    chosen = [args.name] if args.name else sorted(PRESETS)
    for name in chosen:
        cfg = preset(name)
        print(f"[{name}]")
        for key, value in cfg.to_dict().items():
            print(f"  {key} = {value}")
    return 0


# ---------------------------------------------------------------------------------- serve
def _partner_tools() -> tuple[Any, Any, list[str]]:
    """check(name), make(name) and the offered names, for the server's partners."""
    from policies import registry

    def check(name: str) -> None:
        if name == "human":
            return
        if registry.is_model_path(name):
            if not Path(name).is_file():
                raise ValueError(f"no model file {name}")
            return
        if name not in registry.REGISTRY:
            raise ValueError(f"unknown partner {name!r}; choose one of human, "
                             f"{', '.join(registry.names())}, or a path to a model .zip")

    def make(name: str) -> Any:
        controller = registry.make(name)
        if "torch" in sys.modules:
            import torch

            torch.set_num_threads(1)  # decisions are tiny; extra threads only add jitter
        return controller

    offered = ["ts", "ad", "dpmp", "dpmp-coc", "human-fit", "human", "still"]
    return check, make, offered


def _serve_logging() -> None:
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s",
                        datefmt="%H:%M:%S")


def _cmd_serve(args: argparse.Namespace) -> int:
    from server.app import ServerOptions, create_app
    from server.protocol import ProtocolError, load_protocol
    from server.run import serve

    check, make, offered = _partner_tools()
    check(args.partner)
    if args.partner == "human":
        raise ValueError("--partner is quick play's agent; human–human play is chosen on the "
                         "start page or in a protocol")
    preset(args.preset)
    protocols = []
    for path in args.protocol or []:
        try:
            protocols.append(load_protocol(path, check))
        except ProtocolError as err:
            raise ValueError(str(err)) from None
    names = [p.name for p in protocols]
    if len(set(names)) != len(names):
        raise ValueError(f"two protocols share a name: {names}")
    print(f"loading the {args.partner} partner ...", flush=True)
    make(args.partner)  # fail now, not when the first participant arrives
    for p in protocols:
        for name in p.partners:
            if name != "human":
                make(name)
    _serve_logging()
    token = args.token or os.environ.get("HERDING_TOKEN") or secrets.token_urlsafe(18)
    options = ServerOptions(
        recordings=Path(args.recordings), check_partner=check, make_partner=make,
        partner=args.partner, trials=args.trials, preset=args.preset, protocols=protocols,
        countdown_s=args.countdown, partners=offered, token=token, max_trials=args.max_trials)
    app = create_app(options)
    serve(app, args.host, args.port,
          banner=f"herding co-play: quick play with {args.partner} ({args.trials} trials, "
          f"{args.preset}); {len(protocols)} protocol(s); recordings in {args.recordings}/",
          experimenter=f"experimenter?token={token}")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from herding.record import read_trial

    trial = read_trial(args.file)
    if args.check:
        from server.replay import compare_frames, rerun

        _, make, _ = _partner_tools()
        result = compare_frames(trial, rerun(trial, make))
        print(json.dumps(result, indent=1))
        if result["identical"]:
            print(f"{args.file}: the headless re-run gives the same {trial.frames} frames, bit "
                  "for bit")
            return 0
        print(f"{args.file}: the re-run differs from frame {result['first_difference']} "
              f"(largest gap {result['max_difference_m']:.3g} m)", file=sys.stderr)
        return 1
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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``herding`` command."""
    parser = argparse.ArgumentParser(
        prog="herding",
        description="A testbed for human–AI herding (after Patil et al. 2021): evaluate herder "
        "models, calibrate the world against human trials, train the hybrid DRL agents.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    ev = sub.add_parser(
        "eval", help="run bot-vs-bot trials and print the paper's measures",
        description="Run batched bot-vs-bot trials. Prints success (95%% Wilson interval) beside "
        "the paper's figure, completion time median and quartiles, containment and %%OSC; writes "
        "OUT/summary.json and OUT/completion_times.png. With --sweep, the sensitivity study.",
    )
    ev.add_argument("--pair", nargs=2, action="append", metavar=("HERDER0", "HERDER1"),
                    help="controller names for herder 0 and 1 (repeat for several pairs; "
                    "default: dpmp dpmp). Known: dpmp, dpmp-coc, ts, ad, still, or a path to "
                    "a trained model .zip")
    ev.add_argument("--trials", type=int, default=60, help="trials per pair (default 60)")
    ev.add_argument("--seed", type=int, default=1000,
                    help="first seed; trial i uses seed+i (default 1000)")
    ev.add_argument("--preset", default="paper", help=f"task preset: {', '.join(sorted(PRESETS))}")
    ev.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="override a task field, e.g. --set target_max_speed=0.1 (repeatable)")
    ev.add_argument("--param", action="append", metavar="NAME=VALUE",
                    help="override a controller parameter for both herders, e.g. "
                    "--param omega_sr=5.652 (repeatable)")
    ev.add_argument("--osc-window", type=float, default=4.0,
                    help="%%OSC spectral window, s (default 4)")
    ev.add_argument("--record", action="store_true",
                    help="also save every trial as a recording in OUT/recordings/")
    ev.add_argument("--sweep", action="store_true",
                    help="sensitivity study: success against target v_max, ω in S&R, b_θ, the "
                    "inside rule and the contact model; writes OUT/sweep.json and OUT/sweep.png")
    ev.add_argument("--out", required=True, help="output folder (created if missing)")
    ev.set_defaults(func=_cmd_eval)

    ca = sub.add_parser(
        "calibrate", help="check the target physics against recorded human trials",
        description="For each human trial, replay the recorded herder paths against simulated "
        "targets that start where the recorded ones did, and compare target speed statistics "
        "(free targets after 4 s: p50, p95; the ramp from rest: median in 0–1 s, 1–2 s). "
        "Writes OUT/calibration.json.",
    )
    ca.add_argument("--humans", required=True,
                    help="folder of lab-format trials (*.json or *.json.gz)")
    ca.add_argument("--out", required=True, help="output folder (created if missing)")
    ca.add_argument("--seeds-per-trial", type=int, default=4,
                    help="simulated repeats of each human trial (default 4)")
    ca.add_argument("--seed", type=int, default=0, help="first seed of the repeats (default 0)")
    ca.set_defaults(func=_cmd_calibrate)

    co = sub.add_parser(
        "compare", help="measure how human-like each agent is against expert human pairs",
        description="Read human trials (lab files or recordings; expert and novice pairs by "
        "the drivers' type), run each agent as a pair on the experts' layout (trial i starts "
        "where expert trial i mod n started, with seed SEED+i), compute the same behaviour "
        "measures for all (completion time, %OSC, herder speed, distance behind the pursued "
        "target, target switches, angular sweep, herder separation) and report, per measure "
        "and group, the Wasserstein-1 distance from the experts with a 95% bootstrap interval "
        "over trials; the novice-expert distance is the yardstick. Prints the tables and "
        "writes OUT/compare.json, OUT/compare.txt and OUT/distributions.png (distribution "
        "functions overlaid). See the README, 'Agents against humans'.",
    )
    co.add_argument("--humans", required=True,
                    help="folder of human trials: lab files (*.json, *.json.gz) and/or "
                    "recordings (*.jsonl, *.jsonl.gz)")
    co.add_argument("--agents", default="dpmp,dpmp-coc,ts,ad",
                    help="comma-separated agents, each run as a pair with itself (default "
                    "dpmp,dpmp-coc,ts,ad; also still or a path to a trained model .zip)")
    co.add_argument("--preset", default="lab-2020",
                    help="the agents' task; must match the experts' layout apart from the "
                    "speed limit and the start (default lab-2020)")
    co.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="override a task field (repeatable)")
    co.add_argument("--trials", type=int, default=60, help="trials per agent (default 60)")
    co.add_argument("--seed", type=int, default=1000,
                    help="agent trial i uses seed+i; also seeds the bootstrap (default 1000)")
    co.add_argument("--osc-window", type=float, default=4.0,
                    help="%%OSC and angular sweep window, s (default 4)")
    co.add_argument("--bootstrap", type=int, default=500,
                    help="bootstrap replicates per measure (default 500)")
    co.add_argument("--out", required=True, help="output folder (created if missing)")
    co.set_defaults(func=_cmd_compare)

    tr = sub.add_parser(
        "train", help="train a hybrid agent (ts or ad) with PPO",
        description="Train the DRL target-selection (ts) or action-dynamics (ad) hybrid with PPO "
        "on the batched world, following the paper's curriculum as fractions of --steps. Writes "
        "OUT/METHOD.zip, its card OUT/METHOD.card.json, checkpoints and TensorBoard logs.",
    )
    tr.add_argument("method", choices=["ts", "ad"], help="which hybrid agent")
    tr.add_argument("--steps", type=int, default=2_000_000,
                    help="decisions to train for, summed over all rows (default 2,000,000)")
    tr.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    tr.add_argument("--envs", type=int, help="parallel worlds (2 rows each; default 128)")
    tr.add_argument("--hp", action="append", metavar="NAME=VALUE",
                    help="override a hyperparameter, e.g. --hp learning_rate=1e-3 (repeatable)")
    tr.add_argument("--resume", action="store_true",
                    help="continue from the newest checkpoint in OUT/checkpoints")
    tr.add_argument("--out", required=True, help="output folder (created if missing)")
    tr.set_defaults(func=_cmd_train)

    rp = sub.add_parser(
        "reproduce", help="the paper's protocol: train K agents per method, compare the best",
        description="Train --seeds agents per method (ts, ad) in parallel processes, keep the "
        "--keep with the shortest mean episode length over the last 2.5%% of training, run "
        "--trials trials of each on fresh seeds and --keep × --trials DPMP trials; prints the "
        "paper's table and writes OUT/table.json and Fig. 3's boxplots.",
    )
    rp.add_argument("--seeds", type=int, default=3,
                    help="agents per method (default 3; the paper: 20)")
    rp.add_argument("--steps", type=int, default=2_000_000, help="steps per agent")
    rp.add_argument("--keep", type=int, default=3, help="best agents kept per method (3)")
    rp.add_argument("--trials", type=int, default=20, help="trials per kept agent (20)")
    rp.add_argument("--workers", type=int, help="parallel training processes (default: cores)")
    rp.add_argument("--hp", action="append", metavar="NAME=VALUE",
                    help="override a hyperparameter of every run (repeatable)")
    rp.add_argument("--out", required=True, help="output folder (created if missing)")
    rp.set_defaults(func=_cmd_reproduce)

    se = sub.add_parser(
        "serve", help="the co-play server: herd in the browser with an agent or a person",
        description="Start the co-play server (pages, input websocket, viser scene, recordings) "
        "on one port and print its URL. On the start page a participant enters an id and plays "
        "quick-play trials with a partner, or runs an experiment protocol (--protocol). Every "
        "trial is recorded to RECORDINGS/PARTICIPANT/. The experimenter view is at "
        "/experimenter.",
    )
    se.add_argument("--host", default="127.0.0.1",
                    help="interface to listen on (default 127.0.0.1: this machine only)")
    se.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    se.add_argument("--partner", default="ts",
                    help="quick play's default partner: ts, ad, dpmp, dpmp-coc, still or a model "
                    ".zip (default ts)")
    se.add_argument("--trials", type=int, default=3, help="quick play's trials (default 3)")
    se.add_argument("--preset", default="paper", help="quick play's task preset (default paper)")
    se.add_argument("--protocol", action="append", metavar="FILE",
                    help="an experiment protocol (TOML) to offer; repeatable. See "
                    "server/protocols/example.toml")
    se.add_argument("--recordings", default="runs/recordings",
                    help="folder for the recordings (default runs/recordings)")
    se.add_argument("--countdown", type=float, default=3.0,
                    help="seconds the start layout is shown before a trial runs (default 3)")
    se.add_argument("--max-trials", type=int, default=4,
                    help="trials that may run at once (default 4; 0: no limit); participants "
                    "beyond wait, told so. The README's load table shows what one process "
                    "keeps up with")
    se.add_argument("--token",
                    help="the experimenter's token for the live sessions, recordings and "
                    "protocols (default: $HERDING_TOKEN, else a new random one, printed)")
    se.set_defaults(func=_cmd_serve)

    rl = sub.add_parser(
        "replay", help="play a recording back in the browser, or check it against a re-run",
        description="Serve a page that plays the recorded trial in real time (Space plays and "
        "pauses). With --check, run the trial again headless from its config and seed with the "
        "recorded human inputs and agent, and say whether every frame is the same, bit for bit "
        "(exit status 1 if not).",
    )
    rl.add_argument("file", help="a recording (.jsonl or .jsonl.gz)")
    rl.add_argument("--check", action="store_true", help="compare with a headless re-run; no "
                    "server")
    rl.add_argument("--host", default="127.0.0.1", help="interface (default 127.0.0.1)")
    rl.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    rl.set_defaults(func=_cmd_replay)

    from policies import fit as fit_command  # its own module (add_arguments, run)

    fi = sub.add_parser("fit", help="fit a herder model to human trials by simulation (CMA-ES)")
    fit_command.add_arguments(fi)
    fi.set_defaults(func=fit_command.run)

    pr = sub.add_parser("presets", help="list the task presets and their values")
    pr.add_argument("name", nargs="?", choices=sorted(PRESETS), help="one preset only")
    pr.set_defaults(func=_cmd_presets)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``herding`` console command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, ValueError, OSError, TypeError) as err:
        print(f"herding {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"herding {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
