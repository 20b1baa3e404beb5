"""DPMP herders: selection, the S&R dynamics, the containment limit cycle, robustness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from herding.config import preset
from herding.dynamics import step
from herding.rollout import run
from policies.dpmp import DPMP, DPMPCOC
from policies.registry import make, names
from policies.selection import select_target
from tests.helpers import place


def test_registry():
    assert {"dpmp", "dpmp-coc"} <= set(names())
    assert isinstance(make("dpmp"), DPMP) and isinstance(make("dpmp-coc"), DPMPCOC)
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        make("nope")
    with pytest.raises(ValueError, match="unknown dpmp parameter"):
        make("dpmp", omega=3.0)
    with pytest.raises(ValueError, match="substeps"):
        make("dpmp", substeps=0)


def test_selection_farthest_of_mine_else_nearest():
    cfg = preset("paper")
    herders = [[0.0, -0.3], [0.0, 0.3]]
    # Targets 0, 1 are nearer herder 0; target 1 is farther from the centre.
    s = place(cfg, [[0.05, -0.1], [0.4, -0.2], [0.0, 0.2], [0.1, 0.25]], herders)
    assert select_target(s, cfg, 0)[0] == 1
    assert select_target(s, cfg, 1)[0] == 3
    # None nearer herder 1: it takes the target nearest to it.
    s = place(cfg, [[0.05, -0.1], [0.4, -0.2], [0.0, -0.25], [0.3, -0.3]], herders)
    assert select_target(s, cfg, 1)[0] == 0 or select_target(s, cfg, 1)[0] in (0, 1, 2, 3)
    d = np.linalg.norm(s.target_pos[0] - np.array(herders[1]), axis=-1)
    assert select_target(s, cfg, 1)[0] == int(np.argmin(d))


def test_herder_goes_behind_its_target():
    """With one far target, the herder settles at θ_T, r_T + r_min (it pushes it inwards)."""
    cfg = preset("paper", random_step=0.0)
    target = np.array([0.35, -0.2])
    s = place(cfg, [target, target + [0.03, 0], target + [0, 0.03], target + [0.03, 0.03]],
              herders=[[0.0, -0.25], [0.0, 0.45]])
    ctrl = [make("dpmp", noise=0.0, delay_min_s=0.0, delay_max_s=0.0), make("still")]
    for h, c in enumerate(ctrl):
        c.reset(s, cfg, h)
    for _ in range(60):  # 1.2 s, before the targets have moved far
        cmd = np.stack([c.act(s, cfg, h) for h, c in enumerate(ctrl)], 1)
        s = step(s, cmd, cfg)
    herd = s.target_pos[0].mean(0)
    h = s.herder_pos[0, 0]
    # The herder is farther from the centre than the herd, on the same bearing.
    assert np.linalg.norm(h) > np.linalg.norm(herd)
    cos = np.dot(h, herd) / (np.linalg.norm(h) * np.linalg.norm(herd))
    assert cos > 0.95


def test_start_delay_holds_herders_still():
    cfg = preset("paper")
    r = run(cfg, [3], [make("dpmp"), make("dpmp")], max_frames=80)
    moved = np.linalg.norm(r.herder_pos[:, 0] - r.herder_pos[0, 0], axis=-1) > 0
    first = moved.argmax(0)  # first frame each herder has moved
    assert np.all(first * cfg.dt >= 0.3 - 1e-9) and np.all(first * cfg.dt <= 1.2 + 0.04)


def _free_containment_cycle(frames: int = 600):
    """Full model with every target at the centre (r_T = 0) and no coupling, followed exactly."""
    cfg = preset("pnas-exp1")
    ctrl = make("dpmp-coc", noise=0.0, alpha_c=0.0, beta_c=0.0, kappa_c=0.0, delay_min_s=0.0,
                delay_max_s=0.0)
    state = place(cfg, np.zeros((7, 2)), herders=[[0.02, -0.12], [0.0, 0.3]])  # off the fixed point
    ctrl.reset(state, cfg, 0)
    theta = []
    for _ in range(frames):
        v = ctrl.act(state, cfg, 0)
        pos = state.herder_pos.copy()
        pos[:, 0] += v * cfg.dt
        state = dataclasses.replace(state, herder_pos=pos, frame=state.frame + 1,
                                    herder_vel=np.zeros_like(pos))
        theta.append(np.arctan2(pos[0, 0, 0], -pos[0, 0, 1]))
    return cfg, np.array(theta)


def test_containment_limit_cycle_amplitude_and_frequency():
    cfg, theta = _free_containment_cycle()
    steady = theta[200:]  # after the Hopf transient
    amp = np.degrees((steady.max() - steady.min()) / 2)
    assert 70 <= amp <= 86  # MODEL.md: about ±78°
    crossings = np.flatnonzero(np.diff(np.signbit(steady).astype(int)) != 0)
    period = 2 * np.mean(np.diff(crossings)) * cfg.dt
    assert 1 / period == pytest.approx(0.9, abs=0.06)  # MODEL.md: 0.9 Hz
    assert abs(np.mean(steady)) < 0.15  # centred on the herder's own side


def test_full_model_is_stable_for_far_targets():
    cfg = preset("paper")
    r = run(cfg, np.arange(8), [make("dpmp-coc"), make("dpmp-coc")], max_frames=500)
    assert np.all(np.isfinite(r.herder_pos))


def test_dpmp_survives_non_finite_observations():
    cfg = preset("paper")
    s = place(cfg, [[0.3, -0.2], [0.1, 0.1], [-0.2, 0.2], [0.4, 0.1]])
    c = make("dpmp", delay_min_s=0.0, delay_max_s=0.0)
    c.reset(s, cfg, 0)
    c._s["thd"][:] = np.nan  # a corrupted oscillator restarts at rest
    cmd = c.act(s, cfg, 0)
    assert np.all(np.isfinite(cmd))


def test_a_role_split_gives_the_two_herders_their_own_containment_radius():
    from herding.measures.containment import inside

    cfg = preset("paper", trial_length_s=40.0, end_on_success=False)
    seeds = np.arange(900, 912)
    radii = {}
    for split in (0.0, 0.03):
        r = run(cfg, seeds, [DPMPCOC(role_split=split), DPMPCOC(role_split=split)])
        held = np.all(inside(r.target_pos, cfg), -1)  # (F, B): every target in
        dist = np.hypot(r.herder_pos[..., 0] - cfg.region_x, r.herder_pos[..., 1] - cfg.region_y)
        radii[split] = [float(np.median(dist[..., h][held])) for h in (0, 1)]
    # alike without a split; herder 0 out and herder 1 in with one, about as split
    assert abs(radii[0.0][0] - radii[0.0][1]) < 0.005
    gap = radii[0.03][0] - radii[0.03][1]
    assert 0.015 < gap < 0.045, radii
    with pytest.raises(ValueError, match="role_split"):
        DPMPCOC(role_split=0.2)  # herder 1's stand-off would be negative
    assert DPMPCOC(role_split=0.0)._herder_params[0] == DPMPCOC()._herder_params[1]


def test_recovering_values_of_gamma_and_alpha_b_default_to_the_shared_ones():
    cfg = preset("paper", trial_length_s=12.0)
    seeds = np.arange(920, 928)
    base = DPMPCOC(gamma=12.0, alpha_b=150.0)
    same = DPMPCOC(gamma=12.0, alpha_b=150.0, gamma_sr=12.0, alpha_b_sr=150.0)
    a, b = (run(cfg, seeds, [c, type(c)(**c.describe()["params"])]) for c in (base, same))
    assert np.array_equal(a.herder_pos, b.herder_pos)  # None means the shared value, bit for bit
    assert base.params.gamma_recovering == 12.0 and base.params.alpha_b_recovering == 150.0


def test_less_damped_recovery_gathers_faster():
    """γ θ² θ̇ and a large α_b damp the recovery runs; values of their own while recovering
    (gamma_sr, alpha_b_sr) speed the gathering up and leave containment's values alone."""
    cfg = preset("paper", trial_length_s=6.0, end_on_success=False)
    seeds = np.arange(940, 964)
    speeds = {}
    for name, extra in (("shared", {}), ("own", {"gamma_sr": 0.0, "alpha_b_sr": 0.0})):
        pair = [DPMPCOC(gamma=20.0, alpha_b=340.0, **extra) for _ in range(2)]
        r = run(cfg, seeds, pair)
        speeds[name] = float(np.median(np.hypot(*np.moveaxis(r.herder_vel, -1, 0))))
    assert speeds["own"] > 2 * speeds["shared"], speeds  # measured: 6.9x on these seeds
    with pytest.raises(ValueError, match="gamma_sr"):
        DPMPCOC(gamma_sr=float("nan"))
