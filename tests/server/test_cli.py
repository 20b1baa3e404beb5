"""The ``herding`` command line (``server.cli``): eval (pairs, mixed pairs, sweep, recordings),
its errors, and every command's help."""

from __future__ import annotations

import json

import pytest

from policies.registry import names
from server.cli import main

SHORT = ["--set", "trial_length_s=4", "--set", "success_hold_s=1"]


def test_eval_writes_summary_and_plot(tmp_path, capsys):
    out = tmp_path / "ev"
    code = main(["eval", "--pair", "dpmp", "dpmp", "--pair", "dpmp", "dpmp-coc", "--trials", "3",
                 "--seed", "7", *SHORT, "--out", str(out)])
    assert code == 0
    table = capsys.readouterr().out
    assert "dpmp + dpmp" in table and "dpmp + dpmp-coc" in table and "95% CI" in table
    data = json.loads((out / "summary.json").read_text())
    assert [p["pair"] for p in data["pairs"]] == [["dpmp", "dpmp"], ["dpmp", "dpmp-coc"]]
    pair = data["pairs"][0]
    for key in ("success_rate", "completion_times_s", "osc_fraction", "config", "seeds"):
        assert key in pair
    assert pair["seeds"] == [7, 8, 9]
    assert pair["config"]["trial_length_s"] == 4
    assert pair["paper_success_rate"] is None  # not the paper's task: no comparison shown
    assert (out / "completion_times.png").stat().st_size > 1000


def test_eval_paper_preset_shows_paper_figure(tmp_path, capsys):
    assert main(["eval", "--trials", "2", "--out", str(tmp_path)]) == 0
    assert "26.67%" in capsys.readouterr().out
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["pairs"][0]["paper_success_rate"] == pytest.approx(0.2667)


def test_eval_same_seed_same_summary(tmp_path):
    args = ["eval", "--trials", "2", *SHORT, "--seed", "3"]
    main([*args, "--out", str(tmp_path / "a")])
    main([*args, "--out", str(tmp_path / "b")])
    a = json.loads((tmp_path / "a" / "summary.json").read_text())["pairs"][0]
    b = json.loads((tmp_path / "b" / "summary.json").read_text())["pairs"][0]
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b


def test_eval_sweep(tmp_path, monkeypatch):
    from policies import evaluate

    small = [("target_max_speed", "task", [0.0875, 0.1]), ("omega_sr", "model", [11.304, 5.652])]
    monkeypatch.setattr(evaluate, "SWEEP_FACTORS", small)
    assert main(["eval", "--sweep", "--trials", "2", *SHORT, "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "sweep.json").read_text())["rows"]
    assert [(r["factor"], r["value"], r["chosen"]) for r in rows] == [
        ("target_max_speed", 0.0875, True), ("target_max_speed", 0.1, False),
        ("omega_sr", 11.304, True), ("omega_sr", 5.652, False),
    ]
    assert (tmp_path / "sweep.png").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--preset", "nope"], "unknown preset 'nope'"),
        (["--pair", "dpmp", "robot"], "unknown controller 'robot'"),
        (["--set", "target_diameter=-1"], "target_diameter=-1"),
        (["--set", "oops"], "expected NAME=VALUE"),
        (["--param", "omega=2"], "unknown dpmp parameter"),
        (["--trials", "0"], "--trials=0"),
    ],
)
def test_eval_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    assert main(["eval", *args, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_presets_lists_values(capsys):
    assert main(["presets", "pnas-exp1"]) == 0
    text = capsys.readouterr().out
    assert "[pnas-exp1]" in text and "n_targets = 7" in text


def test_help_explains(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    text = capsys.readouterr().out
    assert "--sweep" in text and "--record" in text and "summary.json" in text


@pytest.mark.parametrize(
    "command", [[], *([c] for c in ("eval", "compare", "train", "reproduce", "ship", "presets",
                                    "calibrate", "serve", "replay"))])
def test_every_command_has_help_without_stray_format_marks(capsys, command):
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: herding {' '.join(command)}".rstrip()) and "%%" not in text


def test_the_entry_module_runs_as_a_script():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "server.cli", "presets", "paper"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.startswith("[paper]")


def test_eval_record_saves_readable_recordings(tmp_path):
    from herding.record import read_trial

    assert main(["eval", "--trials", "2", *SHORT, "--seed", "11", "--record",
                 "--out", str(tmp_path)]) == 0
    files = sorted((tmp_path / "recordings").glob("*.jsonl.gz"))
    assert [f.name for f in files] == ["dpmp_dpmp_seed11.jsonl.gz", "dpmp_dpmp_seed12.jsonl.gz"]
    trial = read_trial(files[0])
    assert trial.seed == 11 and trial.drivers[0]["name"] == "dpmp"
    assert trial.drivers[0]["params"]["omega_sr"] == 11.304  # the model's full parameters
    assert trial.config.trial_length_s == 4


def test_calibrate_on_a_folder_of_lab_files(tmp_path, capsys):
    from tests.herding.test_humans import lab_dict, write_lab

    humans = tmp_path / "humans"
    humans.mkdir()
    write_lab(humans / "a.json.gz", lab_dict())
    write_lab(humans / "b.json", lab_dict(region=(0.0, 0.0), hold_s=15))
    assert main(["calibrate", "--humans", str(humans), "--out", str(tmp_path / "cal"),
                 "--seeds-per-trial", "2"]) == 0
    assert "free_p50" in capsys.readouterr().out
    data = json.loads((tmp_path / "cal" / "calibration.json").read_text())
    assert set(data["free_p95"]) == {"simulated", "recorded"}
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["calibrate", "--humans", str(empty), "--out", str(tmp_path / "x")]) == 2
    assert "no *.json" in capsys.readouterr().err


@pytest.mark.parametrize(("hp", "needle"), [
    ("worlds=12.7", "hyperparameter worlds=12.7: expected an integer (worlds is declared int)"),
    ("learning_rate=fast", "learning_rate=fast: expected a number"),
    ("wolrds=12", "unknown hyperparameter(s): wolrds"),
])
def test_train_reads_hp_values_by_their_declared_type(tmp_path, capsys, hp, needle):
    out = tmp_path / "run"
    assert main(["train", "ts", "--steps", "10", "--hp", hp, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_hp_overrides_keep_their_declared_types():
    from policies.train import default_hyperparameters, override

    hp = override(default_hyperparameters("ts"), worlds="12", learning_rate="1e-3", gamma=0.9)
    assert (hp.worlds, hp.learning_rate, hp.gamma) == (12, 1e-3, 0.9)
    assert isinstance(hp.worlds, int) and isinstance(hp.learning_rate, float)
    with pytest.raises(ValueError, match=r"worlds=12\.7"):
        override(hp, worlds=12.7)
    with pytest.raises(ValueError, match="worlds=True"):
        override(hp, worlds=True)


def test_progress_bar_draws_only_on_a_terminal(capsys):
    from herding.commands import progress_bar

    show = progress_bar("dpmp + dpmp")
    for done in (0, 50, 100):
        show(done, 100)
    assert capsys.readouterr().err == ""  # pytest's captured stderr is not a terminal


def test_reproduce_checks_hp_values_before_training(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "--seeds", "1", "--steps", "10", "--hp", "n_epochs=2.5",
                 "--out", str(out)]) == 2
    assert "n_epochs=2.5: expected an integer" in capsys.readouterr().err
    assert not out.exists()


def test_serve_help_lists_the_registry_s_partners(capsys):
    try:
        main(["serve", "--help"])
    except SystemExit:
        pass
    said = " ".join(capsys.readouterr().out.split())
    for name in names():
        assert name in said, name
    assert "human-fit" in said and "ts-fit" in said
