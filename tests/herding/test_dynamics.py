"""The world's physics: caps, the random-walk ramp, repulsion, contacts, walls, the timers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from herding.config import preset
from herding.dynamics import _resolve_contacts, step
from herding.world import reset
from tests.helpers import place


def run_still(config, state, frames):
    cmd = np.zeros(state.herder_pos.shape)
    for _ in range(frames):
        state = step(state, cmd, config)
    return state


def test_target_speed_cap_and_herder_axis_cap():
    cfg = preset("paper")
    state = reset(cfg, np.arange(64))
    rng = np.random.default_rng(1)
    for _ in range(400):
        cmd = rng.normal(0, 3.0, state.herder_pos.shape)  # often beyond 1 m/s
        state = step(state, cmd, cfg)
        speed = np.linalg.norm(state.target_vel, axis=-1)
        assert speed.max() <= cfg.target_max_speed * (1 + 1e-12)
        assert np.abs(state.herder_vel).max() <= cfg.herder_max_speed * (1 + 1e-12)


def test_ramp_from_rest_matches_random_walk():
    """With no herder near, the velocity is g Σ_k (n−k+1) u_k: per-axis variance
    g² σ² n(n+1)(2n+1)/6 with σ² = (2·0.5)²/12 and g = k_roll · 0.6 · dt²."""
    cfg = preset("paper", herder_start_y=0.48, spawn_half_y=0.2, n_targets=3)
    state = reset(cfg, np.arange(3000))
    g = cfg.rolling_factor * cfg.force_scale * cfg.dt**2
    for n in (50, 75):
        state_n = run_still(cfg, state, n)
        predicted_sd = g * np.sqrt((1 / 12) * n * (n + 1) * (2 * n + 1) / 6)
        measured_sd = state_n.target_vel.reshape(-1, 2).std(0)
        assert measured_sd == pytest.approx([predicted_sd] * 2, rel=0.05)
        speed = np.linalg.norm(state_n.target_vel, axis=-1)
        # The speed of a 2-D Gaussian is Rayleigh: median = sd · √(2 ln 2).
        assert np.median(speed) == pytest.approx(predicted_sd * np.sqrt(2 * np.log(2)), rel=0.05)


def test_no_drag_targets_keep_cruising():
    cfg = preset("paper", random_step=0.0, herder_start_y=0.48)
    state = place(cfg, [[-0.5, 0.0], [0.0, 0.1], [0.5, 0.0], [0.2, -0.2]],
                  target_vel=[[0.05, 0.0]] * 4)
    after = run_still(cfg, state, 50)
    assert np.allclose(after.target_vel, 0.05 * np.array([1.0, 0.0]))


def test_repulsion_points_away_from_the_herder():
    cfg = preset("paper", random_step=0.0)
    herder = np.array([0.1, -0.2])
    for offset in ([0.05, 0.0], [-0.03, 0.04], [0.0, 0.1], [0.02, -0.08]):
        t0 = herder + offset
        state = place(cfg, [t0, [0.7, 0.4], [-0.7, 0.4], [-0.7, -0.4]],
                      herders=[herder, [0.0, 0.45]])
        after = step(state, np.zeros((1, 2, 2)), cfg)
        v = after.target_vel[0, 0]
        away = np.asarray(offset) / np.linalg.norm(offset)
        assert np.linalg.norm(v) > 0
        assert np.dot(v, away) == pytest.approx(np.linalg.norm(v))  # parallel, away
        assert np.allclose(after.target_vel[0, 1:], 0.0)  # the others are out of reach


def test_repulsion_resets_the_random_walk():
    cfg = preset("paper")
    state = place(cfg, [[0.0, -0.2], [0.7, 0.4], [-0.7, 0.4], [-0.7, -0.4]],
                  herders=[[0.0, -0.25], [0.0, 0.45]])
    state = dataclasses.replace(state, target_force=np.full((1, 4, 2), 3.0))
    after = step(state, np.zeros((1, 2, 2)), cfg)
    assert np.all(after.target_force[0, 0] == 0.0)
    assert np.all(after.target_force[0, 1:] != 3.0)


def test_inelastic_contact_removes_approach_and_adds_no_energy():
    cfg = preset("paper", random_step=0.0, herder_start_y=0.48)
    d = cfg.target_diameter
    state = place(cfg, [[-0.49 * d, 0.0], [0.49 * d, 0.0], [0.6, 0.3], [-0.6, 0.3]],
                  target_vel=[[0.06, 0.01], [-0.04, 0.0], [0, 0], [0, 0]])
    before = state.target_vel[0, :2]
    after = step(state, np.zeros((1, 2, 2)), cfg)
    p, v = after.target_pos[0, :2], after.target_vel[0, :2]
    assert np.linalg.norm(p[1] - p[0]) >= d * (1 - 1e-9)
    n = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    assert np.dot(v[1] - v[0], n) >= -1e-12  # no approaching normal velocity left
    assert np.allclose(v.sum(0), before.sum(0))  # momentum conserved
    assert (v**2).sum() <= (before**2).sum() + 1e-15
    # Tangential motion is kept: only the normal components change.
    tangent = np.array([-n[1], n[0]])
    assert np.allclose((v - before) @ tangent, 0.0, atol=1e-15)


@pytest.mark.parametrize("friction", [0.0, 0.6, 50.0])
def test_contact_solver_never_adds_energy_in_crowds(friction):
    rng = np.random.default_rng(7)
    d = 0.025
    for t in (3, 4, 7):
        px = rng.uniform(-0.03, 0.03, (500, t))
        py = rng.uniform(-0.03, 0.03, (500, t))
        vx = rng.uniform(-0.09, 0.09, (500, t))
        vy = rng.uniform(-0.09, 0.09, (500, t))
        ke0 = (vx**2 + vy**2).sum(1)
        m0 = np.stack([vx.sum(1), vy.sum(1)])
        _resolve_contacts(px, py, vx, vy, d, passes=3, friction=friction)
        assert np.all((vx**2 + vy**2).sum(1) <= ke0 + 1e-15)
        if friction == 0.0:  # friction's vertical part hands momentum to the floor
            assert np.allclose(np.stack([vx.sum(1), vy.sum(1)]), m0)


@pytest.mark.parametrize("friction", [0.3, 0.6, 50.0])
def test_contact_friction_opposes_the_slip_by_at_most_mu_times_the_normal_impulse(friction):
    """Two rolling discs meeting at an angle: the normal impulse is as without friction; the
    friction's velocity change of each is at most μ times its normal change, and it slows the
    slip of the spheres' surfaces (sideways and vertical) without reversing it."""
    d = 0.025
    start = ([-0.49 * d, 0.49 * d], [0.0, 0.003], [0.06, -0.04], [0.05, -0.02])
    frictionless = [np.array([v], dtype=float) for v in start]
    _resolve_contacts(*frictionless, d, passes=1, friction=0.0)
    arrays = [np.array([v], dtype=float) for v in start]
    _resolve_contacts(*arrays, d, passes=1, friction=friction)
    px, py = arrays[0][0], arrays[1][0]
    n = np.array([px[0] - px[1], py[0] - py[1]])
    n /= np.linalg.norm(n)  # from disc 1 to disc 0
    t = np.array([-n[1], n[0]])
    v0 = np.array(start[2:]).T
    v_free = np.stack([frictionless[2][0], frictionless[3][0]], 1)
    v = np.stack([arrays[2][0], arrays[3][0]], 1)
    normal_change = np.linalg.norm(v_free - v0, axis=1)
    assert np.all(normal_change > 0)  # they did collide
    change = np.linalg.norm(v - v_free, axis=1)
    assert np.all(change <= friction * normal_change + 1e-15)
    if friction == 0.3:  # the cap binds: the slip is not stopped
        assert change == pytest.approx(friction * normal_change, rel=1e-9)

    def slip(u):
        return np.array([(u[0] - u[1]) @ t, -(u[0] + u[1]) @ n])

    before, after = slip(v_free), slip(v)
    assert np.linalg.norm(after) < np.linalg.norm(before)
    assert np.all(after * np.sign(before) >= -1e-15)  # slowed or stopped, never reversed
    if friction == 50.0:
        assert np.allclose(after, 0.0, atol=1e-15)  # enough friction: they roll together
    assert (v**2).sum() <= (v_free**2).sum() + 1e-15


FRICTIONLESS_SHA256 = "ef1f8cd48bf777df293983ef992e2875dc88bb9ef577dd82d0aa66d90268672c"
"""The digest of a crowded trajectory as the world computed it before contact friction
existed (commit 99bd75a; numpy and the compiled step alike)."""


def test_no_contact_friction_is_the_frictionless_world_bit_for_bit():
    """μ = 0 (the default) gives the bits of the world before the field existed; μ > 0 does
    not (the crowd touches). Commands from integers, so no transcendental function of the
    machine's libm enters the digest."""
    import hashlib

    def digest(config):
        state = reset(config, np.arange(16))
        h = hashlib.sha256()
        for k in range(150):
            command = ((7 * k + 13 * np.arange(64.0)) % 17 - 8).reshape(state.herder_pos.shape)
            state = step(state, command / 10, config)
            for a in (state.target_pos, state.target_vel, state.target_force, state.herder_pos):
                h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    cfg = preset("paper", spawn_half_x=0.05, spawn_half_y=0.05)
    assert cfg.contact_friction == 0.0
    assert digest(cfg) == FRICTIONLESS_SHA256
    assert digest(dataclasses.replace(cfg, contact_friction=0.6)) != FRICTIONLESS_SHA256


def test_contact_model_none_lets_targets_overlap():
    cfg = preset("paper", random_step=0.0, herder_start_y=0.48, contact_model="none")
    d = cfg.target_diameter
    state = place(cfg, [[-0.4 * d, 0.0], [0.4 * d, 0.0], [0.6, 0.3], [-0.6, 0.3]])
    after = step(state, np.zeros((1, 2, 2)), cfg)
    assert np.linalg.norm(after.target_pos[0, 1] - after.target_pos[0, 0]) < d


def test_nothing_leaves_the_field():
    cfg = preset("paper", spawn_half_x=0.8, spawn_half_y=0.45)
    state = reset(cfg, np.arange(128))
    rng = np.random.default_rng(3)
    lim_t = np.array([cfg.half_width, cfg.half_height]) - cfg.target_radius
    lim_h = np.array([cfg.half_width, cfg.half_height]) - cfg.herder_radius
    for k in range(1500):
        # Herders sweep hard towards the walls and corners, dragging targets along.
        cmd = np.sign(rng.normal(size=state.herder_pos.shape)) * (5.0 if k % 200 < 100 else 0.5)
        state = step(state, cmd, cfg)
        assert np.all(np.abs(state.target_pos) <= lim_t + 1e-12)
        assert np.all(np.abs(state.herder_pos) <= lim_h + 1e-12)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_commands_are_treated_as_zero(bad):
    cfg = preset("paper")
    state = reset(cfg, [5])
    cmd = np.array([[[bad, 0.5], [0.2, bad]]])
    after = step(state, cmd, cfg)
    assert np.all(np.isfinite(after.herder_pos))
    expected = state.herder_pos + np.array([[[0.0, 0.5], [0.2, 0.0]]]) * cfg.dt
    assert np.allclose(after.herder_pos, expected)
    with pytest.raises(ValueError, match="command has shape"):
        step(state, np.zeros((2, 2)), cfg)


def test_success_after_hold_and_time_limit():
    cfg = preset("paper", spawn_half_x=0.02, spawn_half_y=0.02, herder_start_y=0.45,
                 success_hold_s=0.5, trial_length_s=2.0, random_step=0.0)
    state = reset(cfg, [1, 2])
    state = run_still(cfg, state, 30)
    assert np.all(state.done) and np.all(state.success_frame == 25)
    frozen = step(state, np.ones((2, 2, 2)), cfg)  # done worlds do not change
    assert np.array_equal(frozen.herder_pos, state.herder_pos)
    far = preset("paper", trial_length_s=1.0, success_hold_s=0.5)
    s2 = run_still(far, reset(far, [3]), 60)
    assert s2.done[0] and s2.success_frame[0] == -1 and s2.frame[0] == 50


def test_spawn_within_area_without_overlap(paper):
    state = reset(paper, np.arange(500))
    assert np.all(np.abs(state.target_pos[..., 0]) <= paper.spawn_half_x)
    assert np.all(np.abs(state.target_pos[..., 1]) <= paper.spawn_half_y)
    d = state.target_pos[:, :, None] - state.target_pos[:, None]
    dist = np.linalg.norm(d, axis=-1) + np.eye(4) * 9
    assert dist.min() >= paper.target_diameter
    hexa = preset("pnas-exp1")
    s = reset(hexa, [0, 1])
    r = np.linalg.norm(s.target_pos[0], axis=-1)
    assert np.allclose(sorted(r), [0.0] + [0.096] * 6)
    assert np.array_equal(s.target_pos[0], s.target_pos[1])
