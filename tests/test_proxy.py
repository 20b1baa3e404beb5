"""The human proxy: behaviour cloning of expert trials in the lab's format (tiny data written
here; the tests never read the shared human trials)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from herding.config import preset
from herding.humans import read_human_dir
from herding.rollout import run
from policies.proxy import HumanProxy, demonstrations
from policies.registry import make
from server.cli import main
from tests.test_compare import human_trial
from tests.test_humans import write_lab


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
