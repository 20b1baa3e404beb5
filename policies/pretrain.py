"""A warm start for PPO: clone a heuristic herder before reinforcement learning.

The paper trains from scratch; here the network first imitates a heuristic, then PPO improves
on it. Demonstrations are full trials on their own seeds, labelled at every decision:

- TS: the simplified DPMP pair (58 % success on the paper's task) drives the herders; the label
  is the target its S&R heuristic selects at the decision frame.
- AD: the demonstrator acts in the network's own action space: it heads for the point the
  DPMP is attracted to, (r_T + r_min, θ_T) behind the S&R target, as fast as the action's
  limits allow (``seek_goal``; 80 % success on 20 trials). Cloning the DPMP's own 0.1 s
  displacements instead gave 10 %: its second-order lag does not fit a 0.1 s step.

The value network is fitted to the demonstrations' discounted returns, in the units PPO will
see (rewards divided by the spread of the return, as ``VecNormalize`` does).
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from herding.config import TaskConfig
from herding.frames import SIGN, polar
from herding.measures import frame_reward
from herding.rollout import run
from herding.world import WorldState
from policies.dpmp import DPMPParams
from policies.hybrid import ActionDynamics, make_decision_model
from policies.registry import make
from policies.selection import select_target

__all__ = ["DEMO_SEEDS_START", "clone_heuristic", "demonstrations", "seek_goal"]

DEMO_SEEDS_START = 3_000_000
"""Demonstration trials use seeds from here on (disjoint from evaluation and training)."""


def _frame_state(ro: Any, k: int) -> WorldState:
    """The batch's state at frame k of a recorded rollout (positions and velocities)."""
    f = ro.final
    return WorldState(
        target_pos=ro.target_pos[k], target_vel=ro.target_vel[k],
        target_force=np.zeros_like(ro.target_pos[k]), herder_pos=ro.herder_pos[k],
        herder_vel=ro.herder_vel[k], frame=np.full(f.batch, k), hold=f.hold,
        success_frame=f.success_frame, done=f.done, seed=f.seed,
    )


def _polar_of(pos: np.ndarray, config: TaskConfig, herder: int) -> tuple[np.ndarray, ...]:
    sg = SIGN[herder]
    return polar((pos[:, 0] - config.region_x) * sg, (pos[:, 1] - config.region_y) * sg)


def seek_goal(state: WorldState, config: TaskConfig, herder: int,
              r_min: float = DPMPParams().r_min) -> np.ndarray:
    """AD demonstrator: (a_r, a_θ) in [−1, 1]² towards the DPMP's goal behind the S&R target."""
    r, th = _polar_of(state.herder_pos[:, herder], config, herder)
    k = select_target(state, config, herder)
    r_t, th_t = _polar_of(state.target_pos[np.arange(state.batch), k], config, herder)
    lim = ActionDynamics.limits
    return cast(np.ndarray, np.clip(
        np.stack([(r_t + r_min - r) / lim.max_dr, (th_t - th) / lim.max_dtheta], -1), -1.0, 1.0))


def _ad_demonstrations(config: TaskConfig, worlds: int, gamma: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One trial per world of ``seek_goal`` in the AD training env, every decision recorded."""
    from herding.envs.batched import BatchedHerding

    core = BatchedHerding(config, lambda c: make_decision_model("ad", c), worlds)
    core.seed_sequence(DEMO_SEEDS_START)
    obs = core.reset()
    first = np.ones(2 * worlds, dtype=bool)  # rows still in their first trial
    rec_obs, rec_act, rec_rew, rec_live = [], [], [], []
    while first.any():
        state = cast(WorldState, core.state)  # set by reset()
        act = np.empty((2 * worlds, 2))
        for h in (0, 1):
            act[h::2] = seek_goal(state, config, h)
        r = core.step(act)
        rec_obs.append(obs)
        rec_act.append(act)
        rec_rew.append(r["reward"])
        rec_live.append(first.copy())
        ended = r["terminated"] | r["truncated"]
        first &= ~ended
        obs = r["obs"]
    rew, live = np.stack(rec_rew), np.stack(rec_live)
    ret = np.zeros_like(rew)
    acc = np.zeros(2 * worlds)
    for i in range(len(rew) - 1, -1, -1):  # the last live decision of a row ends its trial
        nxt_live = live[i + 1] if i + 1 < len(rew) else np.zeros_like(live[i])
        acc = np.where(live[i], rew[i] + gamma * np.where(nxt_live, acc, 0.0), 0.0)
        ret[i] = acc
    return np.stack(rec_obs)[live], np.stack(rec_act)[live], ret[live]


def demonstrations(method: str, config: TaskConfig, worlds: int, gamma: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs, actions, returns) at the decisions of ``worlds`` demonstration trials, both
    herders. returns: discounted sums of the per-decision reward (γ per decision) to the end.
    """
    if method == "ad":
        return _ad_demonstrations(config, worlds, gamma)
    seeds = DEMO_SEEDS_START + np.arange(worlds)
    ro = run(config, seeds, [make("dpmp"), make("dpmp")])
    assert ro.target_pos is not None and ro.herder_pos is not None
    model = make_decision_model(method, config)
    fpd = model.frames_per_decision
    length = ro.length
    reward = frame_reward(ro.target_pos, config)  # (F + 1, B), frame k's reward
    decisions = range(0, int(length.max()), fpd)
    obs, act, rew, valid = [], [], [], []
    for k in decisions:
        state = _frame_state(ro, k)
        end = min(k + fpd, ro.target_pos.shape[0] - 1)
        r = reward[k + 1 : end + 1].sum(0)
        rows_obs, rows_act = [], []
        for h in (0, 1):
            rows_obs.append(model.observe(state, config, h))
            rows_act.append(select_target(state, config, h).astype(np.float64)[:, None])
        obs.append(np.stack(rows_obs, 1))  # (B, 2, D)
        act.append(np.stack(rows_act, 1))  # (B, 2, A)
        rew.append(r)
        valid.append(k < length)
    obs_a, act_a = np.stack(obs), np.stack(act)  # (K, B, 2, ·)
    rew_a, valid_a = np.stack(rew), np.stack(valid)  # (K, B)
    ret = np.zeros_like(rew_a)
    acc = np.zeros(worlds)
    for i in range(len(rew_a) - 1, -1, -1):
        acc = np.where(valid_a[i], rew_a[i] + gamma * acc, 0.0)
        ret[i] = acc
    keep = valid_a
    returns = np.repeat(ret[keep][:, None], 2, 1).reshape(-1)
    return (obs_a[keep].reshape(-1, obs_a.shape[-1]).astype(np.float32),
            act_a[keep].reshape(-1, act_a.shape[-1]), returns)


def clone_heuristic(model: Any, method: str, config: TaskConfig, worlds: int, epochs: int,
                    gamma: float, log: Any = print) -> float:
    """Fit ``model``'s policy to the demonstrations (and its value to their returns).

    Returns the scale by which rewards are divided in the value targets (the returns' spread),
    for ``VecNormalize`` to start from. The model is an SB3 PPO on the CPU.
    """
    import torch

    obs, act, ret = demonstrations(method, config, worlds, gamma)
    scale = float(np.std(ret)) or 1.0
    policy = model.policy
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)
    o = torch.as_tensor(obs)
    a = torch.as_tensor(act[:, 0] if method == "ts" else act, dtype=torch.float32)
    if method == "ts":
        a = a.long()
    g = torch.as_tensor(ret / scale, dtype=torch.float32)
    n = len(o)
    batch = 2048
    gen = torch.Generator().manual_seed(0)
    policy.set_training_mode(True)
    for epoch in range(epochs):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for i in range(0, n, batch):
            idx = perm[i : i + batch]
            values, log_prob, _ = policy.evaluate_actions(o[idx], a[idx])
            loss = -log_prob.mean() + 0.5 * ((values.flatten() - g[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        log(f"cloning the {method} demonstrator ({n:,} decisions): epoch {epoch + 1}/{epochs}, "
            f"loss {total / n:.4f}")
    policy.set_training_mode(False)
    return scale
