"""``herding fit``: the parameters and their ranges, the loss, a tiny fit (reproducible,
resumable), the fitted model files and their names in the registry."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from herding.config import preset
from herding.humans import read_human_dir
from herding.measures import MEASURES
from herding.rollout import run
from policies import fitted
from policies.compare import _split_humans, start_state
from policies.dpmp import DPMPCOC, DPMPParams
from policies.fit import (
    EMPTY_TERM,
    PARAMETERS,
    FitSettings,
    Population,
    fit,
    loss_terms,
    reference,
    simulate,
    start_params,
    to_params,
    to_unit,
)
from policies.registry import make
from server.cli import main
from tests.herding.test_humans import write_lab
from tests.policies.test_compare import human_trial

pytest.importorskip("cma")

CONFIG = preset("lab-2020", trial_length_s=4.0, success_hold_s=1.0)
TASK = ["--set", "trial_length_s=4", "--set", "success_hold_s=1"]
TINY = FitSettings(generations=2, popsize=3, trials=3, holdout=1, score_trials=2, seed=3)


def lab_trial(kind: str, swing: float, stretch: float, hz: float = 1.0) -> dict[str, Any]:
    """A tiny lab trial (``tests.policies.test_compare.human_trial``) whose herders swing at
    ``hz`` and whose clock runs ``stretch`` times as slow, so that trials differ in completion
    time."""
    data = human_trial(kind, swing=swing)
    th = swing * np.sin(2 * np.pi * hz * 0.02 * np.arange(len(data["META"]["TimeStamps"])))
    for i, herder in enumerate(data["Herders"]):
        side = 1.0 if herder["IDNumber"] == 1 else -1.0
        herder["Position"] = [{"x": side * 0.18 * np.sin(a), "y": 0.015,
                               "z": side * 0.18 * np.cos(a) + 0.001 * i} for a in th]
    stamps = data["META"]["TimeStamps"]
    data["META"]["TimeStamps"] = [stamps[0] + (t - stamps[0]) * stretch for t in stamps]
    return data


def write_humans(folder: Path) -> Path:
    """Three tiny expert trials and two novice trials in the lab's format, in ``folder``."""
    folder.mkdir()
    for i, (swing, stretch) in enumerate(((0.5, 0.95), (0.7, 1.0), (0.9, 0.9))):
        write_lab(folder / f"e{i}.json.gz", lab_trial("expert", swing, stretch))
    write_lab(folder / "n0.json.gz", lab_trial("novice", 0.15, 1.1, hz=0.3))
    write_lab(folder / "n1.json", lab_trial("novice", 0.25, 1.2, hz=1.0))
    return folder


@pytest.fixture
def humans(tmp_path: Path) -> Path:
    return write_humans(tmp_path / "humans")


def test_every_fitted_parameter_is_a_dpmp_parameter_with_a_documented_range():
    known = {f.name for f in dataclasses.fields(DPMPParams)}
    names = [p.name for p in PARAMETERS]
    assert len(set(names)) == len(names) and set(names) <= known
    start = start_params()
    for p in PARAMETERS:
        assert p.lo < p.hi and len(p.reason) > 20, p
        assert p.lo <= start[p.name] <= p.hi, f"the published {p.name} lies outside its range"
    # the world is not fitted: no task field among the parameters
    assert not set(names) & set(CONFIG.to_dict())
    # a parameter set maps onto the unit cube and back
    assert to_params(to_unit(start)) == pytest.approx(start)
    lo = to_params([-1.0] * len(PARAMETERS))
    assert all(lo[p.name] == p.lo for p in PARAMETERS)
    # every corner of the ranges is a valid model (e.g. delay_min_s <= delay_max_s)
    for corner in (0.0, 1.0):
        DPMPCOC(**to_params([corner] * len(PARAMETERS)))


def test_loss_is_zero_for_the_experts_and_seven_for_the_novices(humans: Path):
    experts, novices, _ = _split_humans(read_human_dir(humans))
    ref = reference(experts, novices)
    from policies.compare import measure_group

    def samples(trials):
        return measure_group("g", "human", trials, [""] * len(trials)).samples

    assert sum(loss_terms(samples(experts), ref).values()) == pytest.approx(0.0)
    assert sum(loss_terms(samples(novices), ref).values()) == pytest.approx(len(MEASURES))
    empty = [{m.name: np.zeros(0) for m in MEASURES}]
    assert set(loss_terms(empty, ref).values()) == {EMPTY_TERM}


def test_a_population_batch_is_each_candidate_run_alone(humans: Path):
    experts, _, _ = _split_humans(read_human_dir(humans))
    cands = [start_params(), to_params([0.3] * len(PARAMETERS))]
    seeds = [5, 6]
    together = simulate(cands, TINY, CONFIG, experts[:2], seeds)
    for k, c in enumerate(cands):
        alone = simulate([c], TINY, CONFIG, experts[:2], seeds)[0]
        for a, b in zip(together[k], alone, strict=True):
            assert a.keys() == b.keys()
            assert all(np.array_equal(a[m], b[m]) for m in a)
    # and a population controller's worlds are those of its controllers alone
    s = np.array([1, 2, 3, 4])
    pop = [Population([DPMPCOC(cube="product"), DPMPCOC(cube="product", r_min=0.04)], 2)
           for _ in range(2)]
    both = run(CONFIG, s, pop, start=start_state(CONFIG, s, experts[:2] * 2))
    first = run(CONFIG, s[2:], [DPMPCOC(cube="product", r_min=0.04) for _ in range(2)],
                start=start_state(CONFIG, s[2:], experts[:2]))
    n = first.herder_pos.shape[0]
    assert np.array_equal(both.herder_pos[:n, 2:], first.herder_pos)


def test_tiny_fit_is_reproducible_and_resumes_to_the_same_result(humans: Path, tmp_path: Path):
    trials = read_human_dir(humans)
    lines: list[str] = []
    a = fit(trials, CONFIG, TINY, tmp_path / "a", log=lines.append)
    assert any(line.startswith("generation   2/2") for line in lines)  # progress per generation
    b = fit(trials, CONFIG, TINY, tmp_path / "b")
    assert a["params"] == b["params"] and a["scores"] == b["scores"]
    # one generation, then resumed to two: the same fit as two in one go
    one = dataclasses.replace(TINY, generations=1)
    fit(trials, CONFIG, one, tmp_path / "c")
    assert (tmp_path / "c" / "fit-state.pkl").exists()
    assert not list((tmp_path / "c").glob("*.partial"))
    c = fit(trials, CONFIG, TINY, tmp_path / "c", resume=True)
    assert c["params"] == a["params"] and c["scores"] == a["scores"]
    assert [h["best"] for h in c["history"]] == [h["best"] for h in a["history"]]
    # a different fit does not resume another's state
    with pytest.raises(ValueError, match="other humans, settings"):
        fit(trials, CONFIG, dataclasses.replace(TINY, popsize=4), tmp_path / "c", resume=True)
    # what is reported: both scores, the split, every parameter within its range
    assert set(a["scores"]) == {"fit", "held_out"}
    assert len(a["experts_held_out"]) == 1 and len(a["experts_fit"]) == 2
    for p in PARAMETERS:
        assert p.lo <= a["params"][p.name] <= p.hi


def test_cli_fit_writes_a_loadable_model_and_card(humans: Path, tmp_path: Path, capsys):
    out = tmp_path / "fit"
    code = main(["fit", "--humans", str(humans), "--out", str(out), *TASK, "--generations",
                 "1", "--popsize", "2", "--trials", "2", "--holdout", "1", "--score-trials",
                 "2"])
    assert code == 0
    printed = capsys.readouterr()
    assert "held out" in printed.out and "generation   1/1" in printed.err
    card = json.loads((out / "human-fit.card.json").read_text())
    for key in ("experts_fit", "experts_held_out", "scores", "seeds", "wall_s", "sha256"):
        assert key in card
    ctrl = fitted.load_fitted(out / "human-fit.json")
    assert ctrl.describe()["name"] == "human-fit" and ctrl.describe()["sha256"] == card["sha256"]
    r = run(preset("paper", trial_length_s=2.0), [0, 1], [ctrl, fitted.load_fitted(
        out / "human-fit.json")])
    assert np.all(np.isfinite(r.herder_pos))


def test_cli_fit_bad_input_is_a_clear_error(humans: Path, tmp_path: Path, capsys):
    assert main(["fit", "--humans", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert "not a folder" in capsys.readouterr().err
    code = main(["fit", "--humans", str(humans), "--out", str(tmp_path / "o"),
                 "--popsize", "1", *TASK])
    assert code == 2 and "popsize" in capsys.readouterr().err
    # the task must be the experts' layout
    assert main(["fit", "--humans", str(humans), "--out", str(tmp_path / "o")]) == 2
    assert "differs from the experts' layout" in capsys.readouterr().err


def test_fitted_model_files_are_checked(tmp_path: Path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(fitted.FittedError, match="not a fitted herder"):
        fitted.load_fitted(bad)
    bad.write_text("{")
    with pytest.raises(fitted.FittedError, match="cannot read"):
        fitted.load_fitted(bad)
    doc = fitted.model_document("dpmp-coc", {"r_min": 0.05})
    doc["params"]["speed"] = 3.0
    fitted.write_model(bad, doc)
    with pytest.raises(fitted.FittedError, match="speed"):
        fitted.load_fitted(bad)


@pytest.mark.skipif(not fitted.SHIPPED.exists(), reason="no shipped fit")
def test_the_shipped_fit_loads_by_name_and_runs():
    card = json.loads(fitted.SHIPPED.with_suffix(".card.json").read_text())
    _, sha = fitted.read_model(fitted.SHIPPED)
    assert card["sha256"] == sha
    ctrl = make("human-fit")
    assert ctrl.describe()["name"] == "human-fit" and ctrl.describe()["cube"] == "product"
    assert make("human-fit", noise=0.0).params.noise == 0.0
    r = run(preset("paper", trial_length_s=3.0), [0, 1], [make("human-fit"), make("ts-fit")])
    assert np.all(np.isfinite(r.herder_pos))
    assert make("ts-fit").describe()["name"] == "ts-fit"


@pytest.mark.skipif(not fitted.SHIPPED.exists(), reason="no shipped fit")
def test_a_recorded_trial_with_the_fit_reruns_bit_for_bit(tmp_path: Path):
    from herding.record import read_trial, trial_from_rollout, write_trial
    from policies import registry
    from server.replay import compare_frames, rerun

    cfg = preset("paper", trial_length_s=6.0)
    pair = [make("human-fit"), make("human-fit")]
    drivers = [c.describe() for c in pair]
    ro = run(cfg, [11], pair)
    write_trial(tmp_path / "t.jsonl.gz", trial_from_rollout(ro, 0, drivers))
    trial = read_trial(tmp_path / "t.jsonl.gz")
    assert trial.drivers[0]["name"] == "human-fit" and trial.drivers[0]["cube"] == "product"
    result = compare_frames(trial, rerun(trial, registry.make_described))
    assert result["identical"], result
