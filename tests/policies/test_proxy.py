"""The human proxy: behaviour cloning of expert trials in the lab's format (tiny data written
here; the tests never read the shared human trials)."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from herding.config import preset
from herding.humans import read_human_dir
from herding.rollout import run
from policies.proxy import HumanProxy, demonstrations, fit_network
from policies.registry import make
from server.cli import main
from tests.helpers import ROOT
from tests.herding.test_humans import write_lab
from tests.policies.test_compare import human_trial


@pytest.fixture
def humans(tmp_path: Path) -> Path:
    folder = tmp_path / "humans"
    folder.mkdir()
    for i, swing in enumerate((0.3, 0.5, 0.7, 0.9)):
        write_lab(folder / f"e{i}.json.gz", human_trial(swing=swing))
    write_lab(folder / "n1.json.gz", human_trial("novice", swing=0.2))
    return folder


def test_the_cloned_velocity_is_the_herders_own_frame_motion_ahead(humans: Path) -> None:
    (trial,) = [t for t in read_human_dir(humans) if str(t.meta["file"]).startswith("e0")]
    path = np.repeat(trial.herder_pos[:1], trial.frames, 0)
    path[:, :, 0] += 0.1 * trial.time_s[:, None]  # both move +x at 0.1 m/s
    trial = dataclasses.replace(trial, herder_pos=path)
    x, y = demonstrations([trial], preset("lab-2020"))
    n = trial.frames - 5
    assert x.shape == (2 * n, 24) and np.all(np.abs(x[:, :8]) <= 1.0 + 1e-6)
    assert np.allclose(y[:n], [0.1, 0.0], atol=1e-5)  # herder 0: as the world
    assert np.allclose(y[n:], [-0.1, 0.0], atol=1e-5)  # herder 1 sees the field rotated


def test_train_human_proxy_clones_the_experts_and_plays(humans: Path, tmp_path: Path,
                                                         capsys) -> None:
    out = tmp_path / "proxy"
    assert main(["train", "human-proxy", "--humans", str(humans), "--epochs", "3",
                 "--out", str(out)]) == 0
    card = json.loads((out / "human-proxy.card.json").read_text())
    assert card["trials_fitted"] == ["e0.json.gz", "e1.json.gz"]
    assert card["trials_validation"] == ["e2.json.gz", "e3.json.gz"]  # novices never used
    assert card["history"][-1]["train_mse"] < card["history"][0]["train_mse"]
    proxy = HumanProxy.load(out / "human-proxy.pt")
    ro = run(preset("lab-2020", trial_length_s=2.0), [3], [proxy, make("dpmp")])
    assert np.all(np.isfinite(ro.herder_pos))
    assert np.any(ro.herder_pos[-1, 0, 0] != ro.herder_pos[0, 0, 0])
    (out / "human-proxy.pt").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="sha256"):
        HumanProxy.load(out / "human-proxy.pt")
    assert "validation mse" in capsys.readouterr().out


def test_train_human_proxy_needs_enough_experts(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "few"
    folder.mkdir()
    write_lab(folder / "e0.json.gz", human_trial())
    assert main(["train", "human-proxy", "--humans", str(folder), "--out",
                 str(tmp_path / "o")]) == 2
    assert main(["train", "human-proxy", "--out", str(tmp_path / "o")]) == 2
    assert "--humans" in capsys.readouterr().err


def test_the_shipped_proxy_is_registered_with_its_card() -> None:
    proxy = make("human-proxy")
    assert proxy.card["method"] == "human-proxy" and len(proxy.card["trials_fitted"]) >= 2


def test_windowed_input_velocities_and_a_longer_lookahead(humans: Path) -> None:
    (trial,) = [t for t in read_human_dir(humans) if str(t.meta["file"]).startswith("e0")]
    path = np.repeat(trial.herder_pos[:1], trial.frames, 0)
    path[:, 0, 0] += 0.05 * trial.time_s ** 2  # herder 0 accelerates along +x at 0.1 m/s²
    trial = dataclasses.replace(trial, herder_pos=path)
    x, y = demonstrations([trial], preset("lab-2020"), lookahead=10, velocity_window=5)
    t, dt = trial.time_s - trial.time_s[0], 0.02
    n = trial.frames - 10
    assert x.shape == (2 * n, 24)
    # input: the mean velocity over the 5 frames before (fewer at the start), m/s → ±1 of 1 m/s
    span = np.minimum(np.arange(trial.frames), 5) * dt
    back = np.where(span > 0, 0.05 * (2 * t - span), 0.0)
    assert np.allclose(x[:n, 2], back[:n], atol=1e-5)
    assert np.allclose(y[:n, 0], 0.05 * (2 * t[:n] + 10 * dt), atol=1e-5)  # 10 frames ahead


def test_input_noise_changes_the_fit_but_not_its_reproducibility() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (600, 4)).astype(np.float32)
    y = np.tanh(x[:, :2])
    _, clean = fit_network(x, y, x, y, 2, 0, log=lambda line: None)
    _, noisy = fit_network(x, y, x, y, 2, 0, log=lambda line: None, input_noise=0.3)
    _, again = fit_network(x, y, x, y, 2, 0, log=lambda line: None, input_noise=0.3)
    assert noisy == again and noisy != clean


@pytest.fixture(scope="module")
def variants() -> ModuleType:
    spec = importlib.util.spec_from_file_location("proxy_variants",
                                                  ROOT / "benchmarks/proxy_variants.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["proxy_variants"] = module
    spec.loader.exec_module(module)
    return module


def test_variant_inputs_mirror_sort_and_drop_velocities(variants: ModuleType,
                                                        humans: Path) -> None:
    config = preset("lab-2020")
    trials = [t for t in read_human_dir(humans) if str(t.meta["file"]).startswith("e")]
    shipped = variants.variant_demonstrations(trials[:1], config, variants.Variant("s"))
    assert all(np.array_equal(a, b) for a, b in zip(shipped, demonstrations(trials[:1], config),
                                                     strict=True))
    v = variants.Variant("m", mirror=True, herder_velocities=False)
    x, y = variants.variant_demonstrations(trials[:1], config, v)
    n = len(shipped[0])
    assert len(x) == 2 * n and np.all(x[:, [2, 3, 6, 7]] == 0.0)
    assert np.allclose(x[n:, 0], -x[:n, 0]) and np.allclose(x[n:, 1], x[:n, 1])
    assert np.allclose(y[n:], y[:n] * [-1.0, 1.0])
    rows = np.zeros((1, 6, 4), np.float32)
    rows[0, 2:, 0] = [0.9, -0.1, 0.5, 0.3]  # targets at these x, the herder at the origin
    out = variants.transform(rows.reshape(1, -1), variants.Variant("o", sort_targets=True), 4)
    assert np.allclose(out.reshape(6, 4)[2:, 0], [-0.1, 0.3, 0.5, 0.9])


def test_a_variant_is_cloned_and_played(variants: ModuleType, humans: Path) -> None:
    trials = [t for t in read_human_dir(humans) if str(t.meta["file"]).startswith("e")]
    row = variants.measure(variants.Variant("v", velocity_window=5, sort_targets=True), trials,
                           trials=2, seed=3, epochs=1, train_seed=0)
    assert row["trials"] == 2 and 0.0 <= row["success"] <= 1.0 and 0.0 <= row["inside"] <= 1.0
    assert row["variant"]["velocity_window"] == 5 and np.isfinite(row["validation_mse"])
