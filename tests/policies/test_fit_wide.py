"""The wide fit of ``herding fit``: the wide parameter space, the losses with the trial
features and the two-sample test, the fit held out by pair and leave-one-pair-out, fitted
models as agents of ``herding compare``, and the clear error without scikit-learn."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from herding.humans import read_human_dir
from herding.measures.features import FEATURES
from policies.compare import _split_humans, measure_group, pair_label
from policies.dpmp import DPMPCOC, DPMPParams
from policies.fit import (
    C2ST_WEIGHT,
    FEATURE_WEIGHT,
    PARAMETERS,
    SPACES,
    WIDE,
    FitSettings,
    at_range_edge,
    feature_terms,
    fit,
    reference,
    score,
    split_experts,
    start_params,
    to_params,
    to_unit,
)
from policies.fitted import FORMAT, VERSION
from server.cli import main
from tests.helpers import ROOT
from tests.herding.test_humans import write_lab
from tests.policies.test_fit import CONFIG, TASK, lab_trial

pytest.importorskip("cma")
pytest.importorskip("sklearn")

TINY = FitSettings(generations=2, popsize=3, trials=4, holdout=1, score_trials=4, seed=3)


def write_pairs(folder: Path) -> Path:
    """Four tiny expert trials of three pairs (7, 8, 8, 9) and two novice trials."""
    folder.mkdir()
    for i, (swing, stretch, pair) in enumerate(((0.5, 0.95, 7), (0.7, 1.0, 8), (0.8, 0.97, 8),
                                                (0.9, 0.9, 9))):
        data = lab_trial("expert", swing, stretch)
        data["META"]["PairNum"] = pair
        write_lab(folder / f"e{i}.json.gz", data)
    for i, (swing, hz) in enumerate(((0.15, 0.3), (0.25, 1.0))):
        data = lab_trial("novice", swing, 1.1 + 0.1 * i, hz=hz)
        data["META"]["PairNum"] = 20 + i
        write_lab(folder / f"n{i}.json.gz", data)
    return folder


@pytest.fixture
def humans(tmp_path: Path) -> Path:
    return write_pairs(tmp_path / "humans")


def test_the_wide_space_holds_the_shipped_one_and_b_theta_kappa_r():
    known = {f.name for f in dataclasses.fields(DPMPParams)}
    assert SPACES["shipped"] is PARAMETERS
    names = [p.name for p in WIDE]
    assert names[:len(PARAMETERS)] == [p.name for p in PARAMETERS]
    assert set(names) - {p.name for p in PARAMETERS} == {"b_theta", "kappa_r"}
    assert set(names) <= known and len(set(names)) == len(names)
    shipped = {p.name: p for p in PARAMETERS}
    published = start_params(space=WIDE)
    widened = 0
    for p in WIDE:
        assert p.lo < p.hi and len(p.reason) > 30, p
        assert p.lo <= published[p.name] <= p.hi, p.name
        if p.name in shipped:  # a range is only ever widened
            assert p.lo <= shipped[p.name].lo and p.hi >= shipped[p.name].hi, p.name
            widened += (p.lo, p.hi) != (shipped[p.name].lo, shipped[p.name].hi)
    assert widened >= 6
    for corner in (0.0, 1.0):  # every corner is a valid model
        DPMPCOC(**to_params([corner] * len(WIDE), WIDE))
    assert to_params(to_unit(published, WIDE), WIDE) == pytest.approx(published)


def test_the_roles_space_adds_the_role_split_and_every_corner_is_a_model():
    from policies.fit import ROLES

    assert SPACES["roles"] is ROLES and ROLES[:len(WIDE)] == WIDE
    split = ROLES[-1]
    assert split.name == "role_split" and split.lo == 0.0 and len(split.reason) > 30
    assert start_params(space=ROLES)["role_split"] == 0.0  # PNAS: both herders alike
    r_min = next(p for p in WIDE if p.name == "r_min")
    assert split.hi < 2 * r_min.lo  # the closer herder's stand-off stays positive
    for corner in (0.0, 1.0):
        DPMPCOC(**to_params([corner] * len(ROLES), ROLES))


def test_the_phases_space_gives_recovery_its_own_gamma_and_alpha_b(tmp_path: Path):
    from policies.fit import PHASES, ROLES

    assert SPACES["phases"] is PHASES
    assert [p.name for p in PHASES] == [p.name for p in ROLES] + ["gamma_sr", "alpha_b_sr"]
    # unset, a recovering value starts at the shared one (the published model: PNAS's γ, α_b)
    start = start_params(space=PHASES)
    assert start["gamma_sr"] == start["gamma"] == DPMPCOC.default_params.gamma
    assert start["alpha_b_sr"] == start["alpha_b"] == DPMPCOC.default_params.alpha_b
    model = tmp_path / "m.json"  # a model fitted without them starts at its own shared ones
    model.write_text(json.dumps({"format": FORMAT, "version": VERSION,
                                 "model": "dpmp-coc", "cube": "product",
                                 "params": {"gamma": 15.0, "alpha_b": 200.0}}))
    start = start_params(space=PHASES, start=str(model))
    assert (start["gamma_sr"], start["alpha_b_sr"]) == (15.0, 200.0)
    for corner in (0.0, 1.0):  # every corner of the space is a model
        DPMPCOC(**to_params([corner] * len(PHASES), PHASES))


def test_start_from_a_fitted_model(tmp_path: Path):
    from policies.fitted import model_document, write_model

    path = tmp_path / "m.json"
    write_model(path, model_document("dpmp-coc", {"beta": 0.07, "kappa_r": 50.0}))
    start = start_params(space=WIDE, start=str(path))
    assert start["beta"] == 0.07 and start["kappa_r"] == 50.0
    assert to_unit(start, WIDE)[[p.name for p in WIDE].index("kappa_r")] == 1.0  # clipped
    assert start["b_r"] == DPMPCOC.default_params.b_r  # not in the file: the published value


def test_feature_terms_and_the_losses(humans: Path):
    experts, novices, _ = _split_humans(read_human_dir(humans))
    ref = reference(experts, novices)
    assert ref["units"] == ["pair 7", "pair 8", "pair 8", "pair 9"]

    def samples(trials):
        g = measure_group("g", "human", trials, [""] * len(trials))
        return [{**s, "features": f, "success": np.array([1.0])}
                for s, f in zip(g.samples, g.features, strict=True)]

    same = feature_terms(samples(experts), ref)
    assert same and set(same) <= {f.name for f in FEATURES}
    assert all(v == pytest.approx(0.0) for v in same.values())
    far = feature_terms(samples(novices), ref)
    assert sum(far.values()) > 1.0
    # a feature one experts' sd away scores 1: shift every expert's features by one sd
    shifted = [{**s, "features": s["features"] + np.nan_to_num(ref["feature_sd"])}
               for s in samples(experts)]
    assert all(v == pytest.approx(1.0) for v in feature_terms(shifted, ref).values())
    units = [f"start {i}" for i in range(len(novices))]
    plain = score(samples(novices), ref)
    with_features = score(samples(novices), ref, "measures+features")
    assert "feature_terms" not in plain
    assert with_features["loss"] == pytest.approx(
        plain["loss"] + FEATURE_WEIGHT * np.mean(list(far.values())))
    both = score(samples(novices) * 2, ref, "measures+c2st", units * 2, seed=1)
    assert 0.0 <= both["c2st_accuracy"] <= 1.0
    assert both["c2st_loss"] == pytest.approx(C2ST_WEIGHT * max(0, 2 * both["c2st_accuracy"]
                                                                - 1))
    assert both["loss"] == pytest.approx(plain["loss"] + both["features_loss"]
                                         + both["c2st_loss"])


def test_holding_out_a_pair_never_fits_on_it(humans: Path):
    experts, _, _ = _split_humans(read_human_dir(humans))
    fit_on, held = split_experts(experts, holdout=3, seed=0, pair="pair 8")
    assert [pair_label(t) for t in held] == ["pair 8", "pair 8"]
    assert "pair 8" not in {pair_label(t) for t in fit_on} and len(fit_on) == 2
    with pytest.raises(ValueError, match="no expert trials of 'pair 5'"):
        split_experts(experts, 1, 0, pair="pair 5")


def test_a_wide_c2st_fit_is_reproducible_and_scores_the_held_out_pair(humans: Path,
                                                                       tmp_path: Path):
    trials = read_human_dir(humans)
    settings = dataclasses.replace(TINY, space="wide", loss="measures+c2st",
                                   holdout_pair="pair 9")
    lines: list[str] = []
    a = fit(trials, CONFIG, settings, tmp_path / "a", log=lines.append)
    assert any("two-sample accuracy" in line for line in lines if line.startswith("generation"))
    assert 0 <= a["best_during_fit"]["c2st_accuracy"] <= 1
    b = fit(trials, CONFIG, settings, tmp_path / "b")
    assert (tmp_path / "a" / "human-fit.json").read_bytes() == \
        (tmp_path / "b" / "human-fit.json").read_bytes()
    assert a["scores"] == b["scores"] and a["history"][-1]["best"] == b["history"][-1]["best"]
    assert set(a["params"]) == {p.name for p in WIDE}
    assert a["experts_held_out"] == ["e3.json.gz"]
    held = a["scores"]["held_out"]["c2st"]
    assert held["n"] == [1, settings.score_trials] and 0 <= held["accuracy"] <= 1
    assert a["scores"]["fit"]["c2st"]["n_groups"][0] == 2  # pairs 7 and 8
    assert "c2st_accuracy" in a["scores"]["fit"] and "feature_terms" in a["scores"]["fit"]
    assert "two-sample" in a["loss_definition"]


def test_cli_leave_pair_out_reports_every_pair(humans: Path, tmp_path: Path, capsys):
    out = tmp_path / "lopo"
    # the fit on every pair comes last: with 4 experts, --holdout 4 would leave none to fit
    # on, which is said before any fit runs
    assert main(["fit", "--humans", str(humans), "--out", str(tmp_path / "y"), *TASK,
                 "--leave-pair-out"]) == 2
    assert "at least one must remain" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()
    code = main(["fit", "--humans", str(humans), "--out", str(out), *TASK, "--leave-pair-out",
                 "--holdout", "1",
                 "--space", "wide", "--loss", "measures+features", "--generations", "1",
                 "--popsize", "2", "--trials", "3", "--score-trials", "3", "--seed", "2"])
    assert code == 0
    printed = capsys.readouterr().out
    lopo = json.loads((out / "lopo.json").read_text())
    assert list(lopo["pairs"]) == ["pair 7", "pair 8", "pair 9"]
    for pair, row in lopo["pairs"].items():
        fitted = json.loads((out / pair.replace(" ", "-") / "fit.json").read_text())
        assert fitted["experts_held_out"] == row["experts_held_out"]
        assert row["held_out"]["c2st"]["n"][0] == len(row["experts_held_out"])
        assert pair in printed
    assert [len(r["experts_held_out"]) for r in lopo["pairs"].values()] == [1, 2, 1]
    assert (out / "lopo.txt").read_text().strip() in printed
    # then the fit itself, on every pair, its card carrying the cross-validation
    card = json.loads((out / "human-fit.card.json").read_text())
    assert card["sha256"] == json.loads((out / "fit.json").read_text())["sha256"]
    assert card["experts_held_out"] != lopo["pairs"]["pair 7"]["experts_held_out"]
    cv = card["leave_pair_out"]
    assert list(cv["pairs"]) == list(lopo["pairs"])
    for pair, row in cv["pairs"].items():
        held = lopo["pairs"][pair]["held_out"]
        assert row["loss"] == held["loss"] and row["c2st"]["accuracy"] == held["c2st"]["accuracy"]
        assert row["gives_it_away"] == held["c2st"]["top_features"][:3]
        assert row["sha256"] == lopo["pairs"][pair]["sha256"]
    # a pair that is not there, and both ways of holding out at once, are errors
    assert main(["fit", "--humans", str(humans), "--out", str(tmp_path / "x"), *TASK,
                 "--holdout-pair", "5"]) == 2
    assert "no expert trials of 'pair 5'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["fit", "--humans", str(humans), "--out", str(tmp_path / "x"), *TASK,
              "--holdout-pair", "7", "--leave-pair-out"])


def test_at_range_edge_names_the_side():
    p = WIDE[0]
    rows = {"pair 7": {"params": {q.name: (q.lo + q.hi) / 2 for q in WIDE} | {p.name: p.hi}}}
    assert at_range_edge(rows, WIDE) == {p.name: [f"pair 7: hi ({p.hi:.4g})"]}


def test_compare_takes_a_fitted_model_file(humans: Path, tmp_path: Path, capsys):
    from policies.fitted import model_document, write_model

    model = tmp_path / "mine.json"
    write_model(model, model_document("dpmp-coc", {"beta": 0.05}))
    out = tmp_path / "cmp"
    code = main(["compare", "--humans", str(humans), "--agents", str(model), "--trials", "4",
                 *TASK, "--out", str(out), "--bootstrap", "20", "--c2st-repeats", "1",
                 "--c2st-permutations", "2"])
    assert code == 0
    report = json.loads((out / "compare.json").read_text())
    names = [g["name"] for g in report["groups"]]
    assert names == ["experts", "novices", str(model)]
    assert report["groups"][2]["drivers"][0]["name"] == "mine"
    assert report["groups"][2]["drivers"][0]["params"]["beta"] == 0.05
    assert main(["compare", "--humans", str(humans), "--agents", str(tmp_path / "no.json"),
                 *TASK, "--out", str(out)]) == 2
    assert "cannot read a fitted model" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["compare", "fit"])
def test_without_scikit_learn_the_error_names_the_fit_extra(humans: Path, tmp_path: Path,
                                                            command: str):
    args = ["--humans", str(humans), "--out", str(tmp_path / "o"), *TASK]
    if command == "compare":
        args += ["--agents", "dpmp", "--trials", "2"]
    code = ("import sys; sys.modules['sklearn'] = None\n"
            "from server.cli import main\n"
            f"sys.exit(main({[command, *args]!r}))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "scikit-learn" in done.stderr and "fit extra" in done.stderr
    assert "Traceback" not in done.stderr
    if command == "compare":  # --no-c2st needs no scikit-learn
        assert "--no-c2st" in done.stderr
        code = code.replace("'--trials', '2'", "'--trials', '2', '--no-c2st'")
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              cwd=ROOT, timeout=300)
        assert done.returncode == 0, done.stderr


def test_the_default_fit_is_unchanged_by_the_new_options(humans: Path, tmp_path: Path):
    """The shipped space and loss take the path they took before the options existed: the
    loss is the measures' sum alone and the parameters those of ``PARAMETERS``."""
    trials = read_human_dir(humans)
    a = fit(trials, CONFIG, TINY, tmp_path / "a")
    assert set(a["params"]) == {p.name for p in PARAMETERS}
    assert a["scores"]["fit"]["loss"] == pytest.approx(sum(a["scores"]["fit"]["terms"].values()))
    assert "feature_terms" not in a["scores"]["fit"]
    assert a["loss_definition"].startswith("sum over the 7 measures") and \
        "two-sample" not in a["loss_definition"]
