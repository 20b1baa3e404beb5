"""The learning environments: API conformance, seeding, frames, reward and episode end."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from herding.config import preset
from herding.dynamics import step
from herding.envs import ENV_ID, HerdingEnv, HerdingParallelEnv, observation_bounds, observe
from herding.measures import frame_reward
from herding.world import reset
from policies.registry import make

SHORT = preset("paper").replace(trial_length_s=1.0, success_hold_s=0.5)
"""A 50-frame trial."""
GATHERED = preset("paper").replace(spawn_half_x=0.02, spawn_half_y=0.02, success_hold_s=0.1)
"""All targets start inside the region; success after 5 frames."""


def _checked(env: gym.Env) -> list[str]:
    """Run check_env on ``env`` and return the warnings it raised."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught]


# ---------------------------------------------------------------- Gymnasium conformance
@pytest.mark.parametrize("partner", ["still", "dpmp"])
@pytest.mark.parametrize("herder", [0, 1])
def test_check_env_passes_without_warnings(partner: str, herder: int) -> None:
    env = gym.make(ENV_ID, partner=make(partner), herder=herder)
    assert _checked(env.unwrapped) == []


@pytest.mark.parametrize("partner", ["still", "dpmp"])
def test_check_env_passes_on_the_raw_env(partner: str) -> None:
    caught = _checked(HerdingEnv(partner=make(partner)))
    # A raw env has no spec, so the checker cannot try other render modes; nothing else.
    assert all("not having a spec" in w for w in caught), caught


@pytest.mark.parametrize("partner", ["still", "dpmp"])
@pytest.mark.parametrize("herder", [0, 1])
def test_stable_baselines3_check_env_passes_without_warnings(partner: str, herder: int) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(HerdingEnv(partner=make(partner), herder=herder), warn=True)
    assert [str(w.message) for w in caught] == []


# ---------------------------------------------------------------- PettingZoo conformance
@pytest.mark.parametrize("config", [None, SHORT], ids=["paper", "short"])
def test_pettingzoo_parallel_api_test_passes_without_warnings(config) -> None:
    from pettingzoo import ParallelEnv
    from pettingzoo.test import parallel_api_test

    env = HerdingParallelEnv(config)
    assert isinstance(env, ParallelEnv) and env.unwrapped is env
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=300)  # SHORT: 50-frame episodes, several resets
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("config", [None, SHORT], ids=["paper", "short"])
def test_pettingzoo_parallel_seed_test_passes(config) -> None:
    from pettingzoo.test import parallel_seed_test

    parallel_seed_test(lambda: HerdingParallelEnv(config), num_cycles=300)


def test_parallel_env_accepts_and_ignores_reset_options() -> None:
    env = HerdingParallelEnv(SHORT)
    a, _ = env.reset(seed=3, options={"anything": 1})
    b, _ = env.reset(seed=3)
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_registration_is_by_entry_point_string() -> None:
    assert gym.spec(ENV_ID).entry_point == "herding.envs.single:HerdingEnv"


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="herder"):
        HerdingEnv(herder=2)
    with pytest.raises(ValueError, match="render"):
        HerdingEnv(render_mode="human")
    with pytest.raises(TypeError, match="Controller"):
        HerdingEnv(partner=object())  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="reset"):
        HerdingEnv().step(np.zeros(2, dtype=np.float32))
    env = HerdingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"config": SHORT})


# ---------------------------------------------------------------- observations
def test_observation_layout_and_bounds() -> None:
    config = preset("paper")
    low, high = observation_bounds(config)
    assert low.shape == high.shape == (24,) and low.dtype == high.dtype == np.float32
    np.testing.assert_array_equal(low, -high)
    hw, hh = config.half_width, config.half_height
    np.testing.assert_allclose(high[:8], [hw, hh, 1, 1, hw, hh, 1, 1], rtol=1e-5)
    np.testing.assert_allclose(high[8:12], [hw, hh, 0.0875, 0.0875], rtol=1e-5)

    state = reset(config, [1, 2, 3])
    obs = observe(state, config, 0)
    assert obs.shape == (3, 24) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:, 8:].reshape(3, 4, 4)[..., :2], state.target_pos, atol=1e-7)
    np.testing.assert_allclose(obs[:, 0:2], state.herder_pos[:, 0], atol=1e-7)
    np.testing.assert_allclose(obs[:, 4:6], state.herder_pos[:, 1], atol=1e-7)


def test_herder_1_sees_the_world_rotated_by_180_degrees() -> None:
    config = preset("paper")
    controllers = [make("dpmp"), make("dpmp")]
    state = reset(config, [4, 5, 6])
    for h, c in enumerate(controllers):
        c.reset(state, config, h)
    for _ in range(150):
        command = np.stack([c.act(state, config, h) for h, c in enumerate(controllers)], 1)
        state = step(state, command, config)
    assert np.abs(state.herder_vel).max() > 0 and np.abs(state.target_vel).max() > 0
    obs0, obs1 = observe(state, config, 0), observe(state, config, 1)
    # Own position and velocity of herder 1 are minus its world ones; the partner is herder 0.
    np.testing.assert_allclose(obs1[:, 0:2], -state.herder_pos[:, 1], atol=1e-7)
    np.testing.assert_allclose(obs1[:, 2:4], -state.herder_vel[:, 1], atol=1e-7)
    np.testing.assert_allclose(obs1[:, 4:6], -state.herder_pos[:, 0], atol=1e-7)
    # The whole row is herder 0's row rotated, with the two herder blocks swapped.
    swapped = np.concatenate([obs0[:, 4:8], obs0[:, 0:4], obs0[:, 8:]], 1)
    np.testing.assert_array_equal(obs1, -swapped)


def test_observations_stay_within_bounds_with_contacts() -> None:
    # DPMP pairs push targets into each other: the cap must hold after contacts too.
    config = preset("paper")
    low, high = observation_bounds(config)
    controllers = [make("dpmp"), make("dpmp")]
    state = reset(config, np.arange(12))
    for h, c in enumerate(controllers):
        c.reset(state, config, h)
    for _ in range(1000):
        command = np.stack([c.act(state, config, h) for h, c in enumerate(controllers)], 1)
        state = step(state, command, config)
        for h in (0, 1):
            obs = observe(state, config, h)
            assert np.all(obs >= low) and np.all(obs <= high)


def test_action_is_in_the_agents_own_frame() -> None:
    env = HerdingEnv(herder=1)
    env.reset(seed=0)
    env.step(np.array([0.5, -0.25], dtype=np.float32))
    assert env.world_state is not None
    np.testing.assert_allclose(env.world_state.herder_vel[0, 1], [-0.5, 0.25], atol=1e-6)


def test_nan_action_counts_as_zero() -> None:
    a, b = HerdingEnv(partner=make("dpmp")), HerdingEnv(partner=make("dpmp"))
    a.reset(seed=9)
    b.reset(seed=9)
    obs_nan = a.step(np.array([np.nan, np.nan], dtype=np.float32))[0]
    obs_zero = b.step(np.zeros(2, dtype=np.float32))[0]
    np.testing.assert_array_equal(obs_nan, obs_zero)


# ---------------------------------------------------------------- seeding
def test_seeded_reset_is_the_trial_of_that_seed() -> None:
    config = preset("paper")
    obs, info = HerdingEnv(config).reset(seed=7)
    np.testing.assert_array_equal(obs, observe(reset(config, 7), config, 0)[0])
    assert info == {"seed": 7, "frame": 0, "success": False, "completion_time_s": None}


def test_same_seed_and_actions_give_identical_observations() -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, (200, 2)).astype(np.float32)
    runs = []
    for _ in range(2):
        env = HerdingEnv(partner=make("dpmp"))
        frames = [env.reset(seed=11)[0]]
        frames += [env.step(a)[0] for a in actions]
        runs.append(np.stack(frames))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = HerdingEnv(partner=make("dpmp")).reset(seed=12)[0]
    assert not np.array_equal(runs[0][0], other)


def test_environments_built_from_one_partner_do_not_share_it() -> None:
    # gymnasium.make_vec passes the same partner object to every sub-environment.
    partner = make("dpmp")
    envs = [HerdingEnv(partner=partner), HerdingEnv(partner=partner)]
    alone = HerdingEnv(partner=make("dpmp"))
    for k, env in enumerate(envs):
        env.reset(seed=20 + k)
    alone.reset(seed=20)
    action = np.zeros(2, dtype=np.float32)
    for _ in range(100):
        first, _ = (env.step(action)[0] for env in envs)
        np.testing.assert_array_equal(first, alone.step(action)[0])


def test_unseeded_reset_reports_a_reproducible_seed() -> None:
    env = HerdingEnv()
    env.reset(seed=3)
    obs, info = env.reset()
    again, _ = HerdingEnv().reset(seed=info["seed"])
    np.testing.assert_array_equal(obs, again)

    penv = HerdingParallelEnv()
    penv.reset(seed=3)
    pobs, pinfos = penv.reset()
    pagain, _ = HerdingParallelEnv().reset(seed=pinfos["herder_0"]["seed"])
    np.testing.assert_array_equal(pobs["herder_1"], pagain["herder_1"])


# ---------------------------------------------------------------- reward and episode end
def test_reward_equals_frame_reward() -> None:
    env = HerdingEnv(partner=make("dpmp"))
    penv = HerdingParallelEnv()
    env.reset(seed=2)
    penv.reset(seed=2)
    for _ in range(60):
        reward = env.step(np.array([0.3, 0.8], dtype=np.float32))[1]
        assert env.world_state is not None
        assert reward == frame_reward(env.world_state.target_pos, env.config)[0]
        rewards = penv.step({"herder_0": np.array([0.2, 0.5]), "herder_1": np.zeros(2)})[1]
        assert penv.world_state is not None
        expected = frame_reward(penv.world_state.target_pos, penv.config)[0]
        assert rewards == {"herder_0": expected, "herder_1": expected}


def test_parallel_env_runs_to_truncation() -> None:
    env = HerdingParallelEnv(SHORT)
    assert env.agents == []
    obs, infos = env.reset(seed=1)
    assert env.agents == env.possible_agents == ["herder_0", "herder_1"]
    for agent in env.possible_agents:
        assert obs[agent] in env.observation_space(agent)
        assert env.action_space(agent).shape == (2,)
    frames = 0
    while env.agents:
        zero = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(zero)
        frames += 1
        assert set(obs) == set(rewards) == set(infos) == set(env.possible_agents)
        assert all(o in env.observation_space(a) for a, o in obs.items())
    assert frames == SHORT.trial_frames == 50
    assert truncations == {"herder_0": True, "herder_1": True}
    assert terminations == {"herder_0": False, "herder_1": False}
    assert infos["herder_0"]["frame"] == 50 and infos["herder_1"]["success"] is False
    with pytest.raises(RuntimeError, match="reset"):
        env.step(zero)
    env.close()


def test_parallel_env_rejects_missing_or_unknown_actions() -> None:
    env = HerdingParallelEnv(SHORT)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing: \\['herder_1'\\]"):
        env.step({"herder_0": np.zeros(2)})
    with pytest.raises(ValueError, match="not agents: \\['herder_2'\\]"):
        env.step({"herder_0": np.zeros(2), "herder_1": np.zeros(2), "herder_2": np.zeros(2)})
    with pytest.raises(ValueError, match="shape"):
        env.step({"herder_0": np.zeros(2), "herder_1": np.zeros((1, 2))})


def test_success_terminates() -> None:
    frames = GATHERED.success_frames
    env = HerdingEnv(GATHERED, partner=make("dpmp"))
    env.reset(seed=5)
    for k in range(1, frames + 1):
        _, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        assert terminated == (k == frames) and not truncated
    assert info["success"] and info["frame"] == frames
    assert info["completion_time_s"] == pytest.approx(GATHERED.success_hold_s)
    with pytest.raises(RuntimeError, match="ended"):
        env.step(np.zeros(2, dtype=np.float32))

    penv = HerdingParallelEnv(GATHERED)
    penv.reset(seed=5)
    for _ in range(frames):
        *_, terminations, truncations, infos = penv.step(
            {"herder_0": np.zeros(2), "herder_1": np.zeros(2)}
        )
    assert terminations == {"herder_0": True, "herder_1": True}
    assert truncations == {"herder_0": False, "herder_1": False}
    assert penv.agents == [] and infos["herder_1"]["success"]


def test_success_without_end_on_success_runs_to_the_time_limit() -> None:
    config = GATHERED.replace(end_on_success=False, trial_length_s=0.2)
    env = HerdingEnv(config)
    env.reset(seed=5)
    ends = [env.step(np.zeros(2, dtype=np.float32))[2:4] for _ in range(config.trial_frames)]
    assert ends == [(False, False)] * (config.trial_frames - 1) + [(False, True)]
