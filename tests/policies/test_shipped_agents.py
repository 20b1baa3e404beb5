"""The shipped hybrid agents load, fit the paper's task and still perform as their cards say."""

from __future__ import annotations

import json

import numpy as np
import pytest

from herding.config import preset
from herding.rollout import run
from policies.hybrid import TRAINED, HybridController, card_path
from policies.registry import make

SHIPPED = [m for m in ("ts", "ad") if (TRAINED / f"{m}.zip").exists()]


def test_an_agent_is_shipped():
    assert SHIPPED, f"no trained agent in {TRAINED}"


@pytest.mark.parametrize("method", SHIPPED)
def test_shipped_agent_matches_its_card(method):
    card = json.loads(card_path(TRAINED / f"{method}.zip").read_text())
    assert card["method"] == method and card["n_targets"] == 4
    assert card["final_evaluation"]["trials"] == 60
    ctrl = make(method)
    assert isinstance(ctrl, HybridController) and ctrl.method == method


@pytest.mark.parametrize("method", SHIPPED)
def test_shipped_agent_regression_on_20_seeded_trials(method):
    """At least 90 % success on 20 seeded trials no training used (deterministic: the same
    seeds give the same trials, so a drop means the agent or the world changed)."""
    cfg = preset("paper")
    r = run(cfg, np.arange(7000, 7020), [make(method), make(method)], record=False)
    rate = float(r.success.mean())
    assert rate >= 0.9, f"{method}: {rate:.0%} success on 20 trials"
