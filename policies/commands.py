"""The policies' ``herding`` subcommands: eval, compare, crossplay, train, reproduce, tune,
ship, fit.

Each handler imports what it needs (the registry, torch and stable-baselines3 through the
hybrid agents) when it runs, so that ``herding --help`` and the other commands stay fast.
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path
from typing import Any

from herding.commands import assignments, check_seed, progress_bar, task_config
from herding.config import PRESETS, ConfigError
from herding.files import atomic_write, atomic_write_json
from policies.sweep import add_ray_option

__all__ = ["register"]


def _check_agents(names_given: list[str], flag: str, what: str,
                  params: dict[str, Any] | None = None) -> None:
    """Every name is a registered controller or a model zip that loads (with ``params``);
    ``what`` names a name in the error ("controller", "agent")."""
    from policies.registry import is_model_path, make, names

    for name in sorted(set(names_given)):
        if name not in names() and not is_model_path(name):
            raise ConfigError(f"{flag}: unknown {what} {name!r}; known: {', '.join(names())}"
                              ", or a path to a model .zip")
        try:
            make(name, **(params or {}))  # a missing or mismatched model fails here, not later
        except TypeError:
            raise ConfigError(f"--param: controller {name!r} takes no parameters") from None


# ---------------------------------------------------------------------------------- eval
def _cmd_eval(args: argparse.Namespace) -> int:
    from policies import evaluate

    config = task_config(args)
    params = assignments(args.param, "--param")
    pairs = [tuple(p) for p in (args.pair or [["dpmp", "dpmp"]])]
    # Every name and parameter is checked before any work starts.
    _check_agents([n for pair in pairs for n in pair], "--pair", "controller", params)
    if args.trials < 1:
        raise ConfigError(f"--trials={args.trials}: must be >= 1")
    check_seed(args.seed)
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
        atomic_write_json(out / "sweep.json", {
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
            progress=progress_bar(label), keep_rollout=args.record,
        )
        results.append(r)
        if args.record:
            _save_recordings(r, out / "recordings")
    print(evaluate.format_table(results))
    tests = [evaluate.pair_tests(r, results[0], args.seed) for r in results[1:]]
    if tests:
        print(f"\ndifferences from {results[0].label} (same seeds; p per comparison, "
              f"{len(tests)} comparisons):")
        print(evaluate.format_tests(tests))
    data = evaluate.summary(results)
    data.update({"preset": args.preset, "osc_window_s": args.osc_window,
                 "tests_against_first_pair": tests})
    atomic_write_json(out / "summary.json", data)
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


# ---------------------------------------------------------------------------------- compare
def _cmd_compare(args: argparse.Namespace) -> int:
    from herding.humans import read_human_dir
    from policies import compare

    config = task_config(args)
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    if not agents:
        raise ConfigError("--agents: name at least one agent, e.g. --agents dpmp,ts")
    for name in agents:
        if agents.count(name) > 1:
            raise ConfigError(f"--agents: {name!r} is named twice")
    _check_agents([a for a in agents if not compare.is_fitted_path(a)], "--agents", "agent")
    for path in (a for a in agents if compare.is_fitted_path(a)):
        from policies.fitted import read_model

        read_model(path)  # a missing or malformed model file fails here, not later
    if args.c2st:
        compare.require_fit_extra("the classifier two-sample test (--c2st, on by default; "
                                  "--no-c2st skips it)")
    for flag, value in (("--trials", args.trials), ("--bootstrap", args.bootstrap),
                        ("--c2st-repeats", args.c2st_repeats)):
        if value < 1:
            raise ConfigError(f"{flag}={value}: must be >= 1")
    if args.c2st_permutations < 0:
        raise ConfigError(f"--c2st-permutations={args.c2st_permutations}: must be >= 0")
    check_seed(args.seed)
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
        bar=progress_bar, c2st=args.c2st, c2st_repeats=args.c2st_repeats,
        c2st_permutations=args.c2st_permutations,
    )
    text = compare.format_report(result.report)
    print(text)
    out = Path(args.out)
    atomic_write_json(out / "compare.json", dict(result.report, humans_folder=str(folder)))
    atomic_write(out / "compare.txt", text + "\n")
    compare.plot_distributions(result.groups, str(out / "distributions.png"),
                               f"{args.preset}: experts against {', '.join(agents)}")
    written = [out / "compare.json", out / "compare.txt", out / "distributions.png"]
    if result.report["c2st"] is not None:
        compare.plot_c2st(result.report["c2st"], str(out / "c2st.png"),
                          f"{args.preset}: classifier two-sample tests against the experts")
        written.append(out / "c2st.png")
    print(f"wrote {', '.join(map(str, written))}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- crossplay
def _names(text: str, flag: str) -> list[str]:
    """A comma-separated list of agent names, each named once."""
    names = [a.strip() for a in text.split(",") if a.strip()]
    if not names:
        raise ConfigError(f"{flag}: name at least one agent, e.g. {flag} dpmp,ts")
    for name in names:
        if names.count(name) > 1:
            raise ConfigError(f"{flag}: {name!r} is named twice")
    return names


def _cmd_crossplay(args: argparse.Namespace) -> int:
    from policies import crossplay, evaluate

    config = task_config(args)
    agents = _names(args.agents, "--agents")
    partners = _names(args.partners, "--partners")
    _check_agents(agents, "--agents", "agent")
    _check_agents(partners, "--partners", "agent")
    reference = args.reference or agents[0]
    if reference not in agents:
        raise ConfigError(f"--reference {reference!r}: name one of --agents "
                          f"({', '.join(agents)})")
    if args.trials < 1:
        raise ConfigError(f"--trials={args.trials}: must be >= 1")
    check_seed(args.seed)
    seeds = list(range(args.seed, args.seed + args.trials))
    print(f"preset {args.preset}: {len(agents)} agents × {len(partners)} partners, "
          f"{args.trials} trials per cell, seeds {seeds[0]}–{seeds[-1]}", file=sys.stderr)
    results = crossplay.crossplay(
        agents, partners, config, seeds, ray_address=args.ray,
        progress=partial(progress_bar, unit="cell") if args.ray else progress_bar)
    rows = crossplay.cells(results)
    tests = crossplay.cell_tests(results, args.seed, reference)
    print(crossplay.format_cells(rows))
    if tests:
        print(f"\nwith each partner, each agent against the reference {reference} (named "
              f"before the trials; a − {reference}; p per comparison, {len(tests)} "
              "comparisons):")
        print(evaluate.format_tests(tests))
    out = Path(args.out)
    atomic_write_json(out / "crossplay.json", {
        "preset": args.preset, "config": config.to_dict(), "seeds": seeds,
        "agents": agents, "partners": partners, "cells": rows, "tests": tests})
    crossplay.heatmap(rows, str(out / "crossplay.png"),
                      f"{args.preset}: {args.trials} trials per cell (agent as herder 0)")
    print(f"wrote {out / 'crossplay.json'} and {out / 'crossplay.png'}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- train
def _cmd_train_proxy(args: argparse.Namespace) -> int:
    from herding.humans import read_human_dir
    from policies.proxy import train_proxy

    if not args.humans:
        raise ConfigError("human-proxy: --humans DIR names the expert trials to clone")
    folder = Path(args.humans)
    if not folder.is_dir():
        raise ConfigError(f"--humans {folder}: not a folder")
    if args.epochs < 1:
        raise ConfigError(f"--epochs={args.epochs}: must be >= 1")
    check_seed(args.seed)
    try:
        card = train_proxy(read_human_dir(folder), Path(args.out), epochs=args.epochs,
                           seed=args.seed, log=lambda line: print(line, file=sys.stderr,
                                                                  flush=True))
    except ValueError as err:
        raise ConfigError(f"--humans {folder}: {err}") from None
    last = card["history"][-1]
    print(f"human-proxy: {len(card['trials_fitted'])} expert trials cloned "
          f"({card['samples']['fitted']:,} herder-frames), validation mse "
          f"{last['validation_mse']:.4f} on {len(card['trials_validation'])} held-out trials; "
          f"model {Path(args.out) / 'human-proxy.pt'}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from policies.train import override, recipe_hyperparameters, train

    if args.method == "human-proxy":
        return _cmd_train_proxy(args)
    if args.humans:
        raise ConfigError("--humans is for human-proxy only")
    if args.steps < 1:
        raise ConfigError(f"--steps={args.steps}: must be >= 1")
    check_seed(args.seed)
    changes: dict[str, Any] = assignments(args.hp, "--hp", parse=False)
    if args.envs is not None:
        changes["worlds"] = args.envs
    hp = override(recipe_hyperparameters(args.recipe, args.method), **changes)
    card = train(args.method, args.steps, args.seed, Path(args.out), hp, resume=args.resume,
                 progress_bar=sys.stderr.isatty(), recipe=args.recipe)
    final = card["final_evaluation"]
    print(f"{args.method}: {card['steps']:,} steps in {card['wall_time_s']:.0f} s "
          f"({card['steps_per_s']:,.0f} steps/s); success on {final['trials']} held-out trials "
          f"{100 * final['success_rate']:.1f}%; model {Path(args.out) / (args.method + '.zip')}")
    return 0


# ---------------------------------------------------------------------------------- reproduce
def _per_method(values: list[str] | None, flag: str) -> int | dict[str, int] | None:
    """``--seeds 5`` → 5 (every method); ``--seeds ts=5 --seeds ad=2`` → {"ts": 5, "ad": 2}."""
    if not values:
        return None
    if len(values) == 1 and "=" not in values[0]:
        try:
            return int(values[0])
        except ValueError:
            raise ConfigError(f"{flag} {values[0]!r}: expected a whole number N or METHOD=N"
                              ) from None
    given = assignments(values, flag)
    wrong = [f"{k}={v!r}" for k, v in given.items() if not isinstance(v, int)]
    if wrong:
        raise ConfigError(f"{flag} {', '.join(wrong)}: expected METHOD=N, N a whole number "
                          "(one N alone applies to every method)")
    return given


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from policies.reproduce import format_progress, format_reproduce, progress, reproduce

    if args.status:
        print(format_progress(progress(Path(args.out))))
        return 0
    if args.ray is not None and args.workers is not None:
        raise ConfigError("--workers counts processes on this machine; with --ray the "
                          "cluster's CPUs decide")
    table = reproduce(Path(args.out), protocol=args.protocol,
                      seeds=_per_method(args.seeds, "--seeds"),
                      steps=_per_method(args.steps, "--steps"), keep=args.keep,
                      trials=args.trials, dpmp_trials=args.dpmp_trials, recipe=args.recipe,
                      workers=args.workers, hp_overrides=assignments(args.hp, "--hp", parse=False),
                      ray_address=args.ray, beside=args.beside or (),
                      progress=progress_bar("training", unit="run"))
    print(format_reproduce(table))
    print(f"wrote {Path(args.out) / 'table.json'}, table.txt and figure.png", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- tune
def _cmd_tune(args: argparse.Namespace) -> int:
    from policies.tune import format_tune, tune

    summary = tune(args.method, Path(args.out), candidates=args.candidates, seeds=args.seeds,
                   steps=args.steps, recipe=args.recipe,
                   fixed=assignments(args.hp, "--hp", parse=False), seed=args.seed,
                   log=lambda line: print(line, file=sys.stderr, flush=True), score=args.score)
    print(format_tune(summary))
    print(f"wrote {Path(args.out) / 'tune.json'}, tune.txt and curves.png", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------- ship
def _cmd_ship(args: argparse.Namespace) -> int:
    from policies.hybrid import trained_dir
    from policies.ship import parse_rule, parse_seeds, ship

    keys = parse_rule(args.select)
    validation = parse_seeds(args.validation_seeds, "--validation-seeds")
    test = parse_seeds(args.test_seeds, "--test-seeds")
    if set(validation) & set(test):
        raise ConfigError("--validation-seeds and --test-seeds overlap: a model chosen on its "
                          "test trials would be tested on what chose it")
    if args.min_steps < 0:
        raise ConfigError(f"--min-steps={args.min_steps}: must be >= 0")
    into = Path(args.into) if args.into else trained_dir()
    # The card records the command in full, every default spelled out (not --into: a place).
    command = [args.run, "--name", args.name, "--select", ",".join(keys),
               "--validation-seeds", f"{validation[0]}-{validation[-1]}",
               "--test-seeds", f"{test[0]}-{test[-1]}", "--min-steps", str(args.min_steps)]
    if args.candidates_from:
        command += ["--candidates-from", args.candidates_from]
    card = ship(Path(args.run), args.name, into, keys, validation, test, args.min_steps,
                args.candidates_from, command,
                log=lambda line: print(line, file=sys.stderr, flush=True))
    sel, final = card["selection"], card["final_evaluation"]
    median = "—" if final["median_time_s"] is None else f"{final['median_time_s']:.2f} s"
    print(f"{args.name}: {sel['chosen']} of {len(sel['candidates'])} candidates "
          f"({card['steps']:,} steps; {sel['rule']}); test success "
          f"{100 * final['success_rate']:.2f}% on {final['trials']} trials, median {median}")
    return 0


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add eval, compare, train, reproduce, ship and fit to the ``herding`` command's
    subparsers."""
    ev = sub.add_parser(
        "eval", help="run bot-vs-bot trials and print the paper's measures",
        description="Run batched bot-vs-bot trials. Prints success (95% Wilson interval) beside "
        "the paper's figure, completion time median and quartiles, containment and %OSC; writes "
        "OUT/summary.json and OUT/completion_times.png. With --sweep, the sensitivity study.",
    )
    from policies.registry import names

    ev.add_argument("--pair", nargs=2, action="append", metavar=("HERDER0", "HERDER1"),
                    help="controller names for herder 0 and 1 (repeat for several pairs; "
                    f"default: dpmp dpmp). Known: {', '.join(names())}, or a path to a "
                    "trained model .zip")
    ev.add_argument("--trials", type=int, default=60, help="trials per pair (default 60)")
    ev.add_argument("--seed", type=int, default=1000,
                    help="first seed; trial i uses seed+i (default 1000)")
    ev.add_argument("--preset", default="paper",
                    help=f"task preset: {', '.join(sorted(PRESETS))} (default paper)")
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

    co = sub.add_parser(
        "compare", help="measure how human-like each agent is against expert human pairs",
        description="Read human trials (lab files or recordings; expert and novice pairs by "
        "the drivers' type), run each agent as a pair on the experts' layout (trial i starts "
        "where expert trial i mod n started, with seed SEED+i), compute the same behaviour "
        "measures for all (completion time, %OSC, herder speed, distance behind the pursued "
        "target, target switches, angular sweep, herder separation) and report, per measure "
        "and group, the Wasserstein-1 distance from the experts with a 95% bootstrap interval "
        "over trials; the novice-expert distance is the yardstick. Unless --no-c2st, a "
        "classifier two-sample test of each group against the experts (trial features from "
        "positions every 0.2 s, grouped cross-validation, permutation p) and, per expert pair "
        "left out, the test and the distances against that pair. Prints the tables and "
        "writes OUT/compare.json, OUT/compare.txt, OUT/distributions.png (distribution "
        "functions overlaid) and OUT/c2st.png. See the README, 'Agents against humans'.",
    )
    co.add_argument("--humans", required=True,
                    help="folder of human trials: lab files (*.json, *.json.gz) and/or "
                    "recordings (*.jsonl, *.jsonl.gz)")
    co.add_argument("--agents", default="dpmp,dpmp-coc,ts,ad",
                    help="comma-separated agents, each run as a pair with itself (default "
                    "dpmp,dpmp-coc,ts,ad; also still, a path to a trained model .zip or to a "
                    "fitted herder .json of herding fit)")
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
    co.add_argument("--c2st", action=argparse.BooleanOptionalAction, default=True,
                    help="the classifier two-sample tests, against all experts and per expert "
                    "pair left out (default on; needs scikit-learn, the fit extra)")
    co.add_argument("--c2st-repeats", type=int, default=10,
                    help="fold assignments of the two-sample test's cross-validation (default 10)")
    co.add_argument("--c2st-permutations", type=int, default=100,
                    help="label permutations of each two-sample test, each a full "
                    "cross-validation (default 100)")
    co.add_argument("--out", required=True, help="output folder (created if missing)")
    co.set_defaults(func=_cmd_compare)

    cp = sub.add_parser(
        "crossplay", help="every agent with every partner on the same seeds",
        description="Run every agent (herder 0) with every partner (herder 1) on the same "
        "seeds, each cell one batch as in eval. Prints each cell's success (95% Wilson "
        "interval), median completion time, containment and %OSC at 2/4/8 s windows, and, "
        "with each partner, each agent's differences from the reference agent (--reference, "
        "named before the trials; paired tests on the shared seeds: McNemar, sign-flip, and "
        "the unpaired ones beside them; completion time also censored at the trial length: "
        "Kaplan-Meier median, restricted mean); writes OUT/crossplay.json "
        "({\"cells\": [...], \"tests\": [...]}) and the heatmap OUT/crossplay.png.",
    )
    cp.add_argument("--agents", required=True,
                    help="comma-separated agents as herder 0 (registry names or model .zip paths)")
    cp.add_argument("--partners", required=True, help="comma-separated partners as herder 1")
    cp.add_argument("--reference", metavar="AGENT",
                    help="the agent every other is tested against, with each partner: one of "
                    "--agents, chosen before the trials (default: the first of --agents)")
    cp.add_argument("--trials", type=int, default=60, help="trials per cell (default 60)")
    cp.add_argument("--seed", type=int, default=1000,
                    help="first seed; trial i uses seed+i in every cell (default 1000)")
    cp.add_argument("--preset", default="paper",
                    help=f"task preset: {', '.join(sorted(PRESETS))} (default paper)")
    cp.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="override a task field (repeatable)")
    add_ray_option(cp, "the cells")
    cp.add_argument("--out", required=True, help="output folder (created if missing)")
    cp.set_defaults(func=_cmd_crossplay)

    tr = sub.add_parser(
        "train", help="train a hybrid agent (ts or ad) or the end-to-end baseline (e2e) with PPO",
        description="Train the DRL target-selection (ts) or action-dynamics (ad) hybrid, or the "
        "end-to-end baseline (e2e), with PPO "
        "on the batched world, following the paper's curriculum as fractions of --steps. Writes "
        "OUT/METHOD.zip and its card OUT/METHOD.card.json, OUT/checkpoints/ (each checkpoint "
        "zip with its own card) and TensorBoard logs (OUT/tb/). `herding ship OUT` then picks "
        "the model to ship.",
    )
    tr.add_argument("method", choices=["ts", "ad", "e2e", "human-proxy"],
                    help="which agent: the hybrids ts and ad, the end-to-end baseline e2e "
                    "(one network, no DPMP, no heuristic; trained from scratch), or the "
                    "human proxy (behaviour cloning of the expert trials in --humans)")
    tr.add_argument("--humans", metavar="DIR",
                    help="human-proxy: folder of human trials (lab files or recordings); the "
                    "expert pairs are cloned")
    tr.add_argument("--epochs", type=int, default=30,
                    help="human-proxy: passes over the demonstrations (default 30)")
    tr.add_argument("--steps", type=int, default=2_000_000,
                    help="decisions to train for, summed over all rows (default 2,000,000)")
    tr.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    tr.add_argument("--envs", type=int,
                    help="parallel worlds, 2 rows each (default: the recipe's, 128 or for the "
                    "paper recipe 80; the same as --hp worlds=N)")
    tr.add_argument("--recipe", default="default",
                    help="the hyperparameters to start from (--hp changes them): default (the "
                    "project's tuned settings, with the cloning warm start), paper (the "
                    "paper's training as it states it: from scratch, the curricula as §4.2 "
                    "writes them, PPO with Unity ML-Agents' defaults; "
                    "policies.train.paper_hyperparameters) or scratch (the paper's with what "
                    "the search of TS from scratch found; AD and e2e: the paper's; "
                    "policies.train.scratch_hyperparameters). A --resume names the run's recipe")
    tr.add_argument("--hp", action="append", metavar="NAME=VALUE",
                    help="override a hyperparameter (a field of policies.train.Hyperparameters, "
                    "read as its declared type), e.g. --hp learning_rate=1e-3 (repeatable)")
    tr.add_argument("--resume", action="store_true",
                    help="continue from the newest readable checkpoint in OUT/checkpoints")
    tr.add_argument("--out", required=True, help="output folder (created if missing)")
    tr.set_defaults(func=_cmd_train)

    from policies.reproduce import PROTOCOLS

    paper = PROTOCOLS["paper"]
    rp = sub.add_parser(
        "reproduce", help="a training protocol: train K agents per method, compare the best",
        description="Run a protocol: train --seeds agents per method in parallel processes (or "
        "as Ray tasks on a cluster, --ray), keep the --keep with the shortest mean episode "
        "length over their last 0.25 M steps, play --trials trials of each on fresh seeds (from "
        "2000) and --dpmp-trials DPMP trials on the same seeds; print the table and write "
        "OUT/table.json, OUT/table.txt and OUT/figure.png (every run's learning curve, Fig. 3). "
        "The paper's protocol takes 13-18 CPU-hours by the runs so far. "
        + " ".join(f"'{p.name}': {p.description}." for p in PROTOCOLS.values()) + " Stopped, "
        "it resumes: run the same command again; every change from the "
        "protocol is listed in the table as a deviation.",
    )
    rp.add_argument("--protocol", choices=sorted(PROTOCOLS), default="quick",
                    help="which protocol (default quick; paper: the paper's)")
    rp.add_argument("--seeds", action="append", metavar="[METHOD=]N",
                    help="runs per method: N for every method, or METHOD=N (repeatable); "
                    "default the protocol's (paper: "
                    + ", ".join(f"{m}={n}" for m, n in paper.runs.items()) + ")")
    rp.add_argument("--steps", action="append", metavar="[METHOD=]N",
                    help="steps per run, as --seeds; default the protocol's (paper: "
                    + ", ".join(f"{m}={n}" for m, n in paper.steps.items()) + ")")
    rp.add_argument("--keep", type=int,
                    help=f"best runs kept per method (default {paper.keep})")
    rp.add_argument("--trials", type=int,
                    help=f"trials per kept run (default {paper.trials})")
    rp.add_argument("--dpmp-trials", type=int,
                    help=f"trials of the DPMP pair (default {paper.dpmp_trials})")
    rp.add_argument("--recipe", help="the runs' recipe (default the protocol's: paper or "
                    "default; see herding train --recipe)")
    rp.add_argument("--beside", action="append", metavar="AGENT",
                    help="an agent (registered name or model zip) shown beside the protocol's "
                    "on the DPMP's seeds, labelled with how it was trained (repeatable)")
    rp.add_argument("--workers", type=int,
                    help="parallel training processes (default: the number of cores)")
    add_ray_option(rp, "the training runs")
    rp.add_argument("--hp", action="append", metavar="NAME=VALUE",
                    help="override a hyperparameter of every run, read as its declared type "
                    "(repeatable)")
    rp.add_argument("--out", required=True,
                    help="output folder (created if missing; an earlier run there resumes)")
    rp.add_argument("--status", action="store_true",
                    help="only say where the protocol in --out stands (each run's steps, CPU "
                    "seconds and latest held-out success; the CPU-hours left, estimated) and "
                    "exit; it trains nothing and may run beside the protocol")
    rp.set_defaults(func=_cmd_reproduce)

    from policies.tune import SCORES

    tu = sub.add_parser(
        "tune", help="search a training recipe's hyperparameters (Optuna, pruned, resumable)",
        description="Search what the paper leaves open (policies/tune.py, SPACES: learning "
        "rate, gamma, entropy, epochs, lambda, reward scaling, training trial length, and "
        "TS's training decision period, or AD's initial action noise, radial noise and "
        "action hold) on top of --recipe with Optuna's TPE sampler. Each candidate trains "
        "--seeds runs of --steps steps (training seeds from 100) and scores each by its final "
        "model's held-out success on 40 trials (seeds 700000-700039; with --hp "
        "curriculum=first, the first curriculum stage trains throughout and is what they "
        "play); a candidate below the median of the earlier ones after a run is stopped "
        "there. Stopped, it resumes: run the same command again. Writes OUT/tune.json, "
        "OUT/tune.txt (best first, with the best's --hp flags) and OUT/curves.png.",
    )
    tu.add_argument("method", choices=["ts", "ad", "e2e"], help="which agent")
    tu.add_argument("--candidates", type=int, default=20,
                    help="candidates to finish or prune (default 20; more on a later call)")
    tu.add_argument("--seeds", type=int, default=3, help="runs per candidate (default 3)")
    tu.add_argument("--steps", type=int, default=1_000_000,
                    help="steps per run (default 1,000,000; the paper's budgets are 10 M and "
                    "25 M)")
    tu.add_argument("--recipe", default="paper",
                    help="the recipe searched on top of (default paper: from scratch)")
    tu.add_argument("--hp", action="append", metavar="NAME=VALUE",
                    help="fix a hyperparameter of every run (taken out of the search; "
                    "repeatable)")
    tu.add_argument("--seed", type=int, default=0, help="the sampler's seed (default 0)")
    tu.add_argument("--score", choices=list(SCORES), default="success",
                    help="what scores a run: its held-out success (default) or its mean "
                    "return per herder (the paper's reward over each trial: graded where no "
                    "run succeeds, but it can rank a slower success higher)")
    tu.add_argument("--out", required=True,
                    help="output folder (created if missing; a search there resumes)")
    tu.set_defaults(func=_cmd_tune)

    sh = sub.add_parser(
        "ship", help="choose a model of a training run by a recorded rule and ship it",
        description="Validate every model of the training run RUN that has a card (RUN/METHOD.zip "
        "and RUN/checkpoints/*.zip) as a pair with itself on the validation seeds, rank them by "
        "--select, copy the best to INTO/NAME.zip unchanged and write its whole card "
        "INTO/NAME.card.json: the run's record of it, the rule, every candidate's validation "
        "figures, the test figures on --test-seeds and the zip's SHA-256.",
    )
    sh.add_argument("run", metavar="RUN",
                    help="the training run's folder (the --out of herding train)")
    sh.add_argument("--name", required=True, help="the shipped agent's name: INTO/NAME.zip")
    sh.add_argument("--select", default="success,median_time,latest", metavar="RULE",
                    help="comma-separated ranking keys, best first: success (highest on the "
                    "validation seeds), median_time (shortest median completion time), latest "
                    "(most steps); default success,median_time,latest")
    sh.add_argument("--validation-seeds", default="600000-600079", metavar="FIRST-LAST",
                    help="the trials that choose (default 600000-600079: 80 trials no training "
                    "or test uses)")
    sh.add_argument("--test-seeds", default="1000-1059", metavar="FIRST-LAST",
                    help="the trials of the card's final evaluation (default 1000-1059, the "
                    "paper's 60)")
    sh.add_argument("--min-steps", type=int, default=0,
                    help="only models with at least this many training steps (default 0)")
    sh.add_argument("--candidates-from", metavar="TEXT",
                    help="how the card describes where the candidates came from (default: the "
                    "run folder and how many models it held)")
    sh.add_argument("--into", help="folder of the shipped agents (default: the package's "
                    "trained/)")
    sh.set_defaults(func=_cmd_ship)

    from policies import fit as fit_command  # its own module: add_arguments, run

    fi = sub.add_parser(
        "fit", help="fit a herder model to human trials by simulation (CMA-ES)",
        description="Fit the full DPMP's parameters to the expert pairs of --humans by "
        "simulation: CMA-ES on the W1 distances of the behaviour measures from the experts, "
        "each over the novice yardstick; cross-validated on held-out experts. Writes "
        "OUT/fit.json, OUT/human-fit.json and its card; OUT/fit-state.pkl resumes (--resume).",
    )
    fit_command.add_arguments(fi)
    fi.set_defaults(func=fit_command.run)
