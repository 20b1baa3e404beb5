"""A trial is (config, seed): the same alone, inside a batch of any size, in any order."""

from __future__ import annotations

import numpy as np
import pytest

from herding.config import preset
from herding.rollout import run
from policies.registry import make


@pytest.mark.parametrize("model", ["dpmp", "dpmp-coc"])
def test_trial_alone_equals_trial_in_batch_of_64(model):
    cfg = preset("paper", trial_length_s=6.0, success_hold_s=2.0)
    batch = run(cfg, np.arange(100, 164), [make(model), make(model)])
    for i in (0, 17, 63):
        alone = run(cfg, [100 + i], [make(model), make(model)])
        n = alone.target_pos.shape[0]
        assert np.array_equal(alone.target_pos[:, 0], batch.target_pos[:n, i])
        assert np.array_equal(alone.herder_pos[:, 0], batch.herder_pos[:n, i])
        assert alone.final.frame[0] == batch.final.frame[i]


def test_batch_order_and_repeat_do_not_matter():
    cfg = preset("paper", trial_length_s=4.0)
    a = run(cfg, [5, 6, 7], [make("dpmp"), make("dpmp")])
    b = run(cfg, [7, 5, 6], [make("dpmp"), make("dpmp")])
    assert np.array_equal(a.target_pos[:, 0], b.target_pos[:, 1])
    assert np.array_equal(a.herder_pos[:, 2], b.herder_pos[:, 0])
    c = run(cfg, [5, 6, 7], [make("dpmp"), make("dpmp")])
    assert np.array_equal(a.target_pos, c.target_pos)


def test_different_seeds_differ():
    cfg = preset("paper", trial_length_s=1.0)
    r = run(cfg, [1, 2], [make("dpmp"), make("dpmp")])
    assert not np.array_equal(r.target_pos[:, 0], r.target_pos[:, 1])
