"""Training throughput and decision latency of the hybrid agents.

    .venv/bin/python benchmarks/training.py            # both methods, about a minute
    .venv/bin/python benchmarks/training.py --steps 50000

For each method: environment steps per second of the batched training env alone (random
actions), and of a full PPO run (collection + gradient steps) with the default hyperparameters.
Then, for each shipped agent in trained/: the time to load it, and the time one decision takes
for one world (observation, network, motion), as the co-play server would call it.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from herding.config import preset
from herding.envs.batched import BatchedHerding
from policies.hybrid import TRAINED, HybridController, make_decision_model
from policies.train import default_hyperparameters


def env_steps_per_s(method: str, worlds: int, decisions: int) -> float:
    core = BatchedHerding(preset("paper"), lambda c: make_decision_model(method, c), worlds)
    core.reset()
    rng = np.random.default_rng(0)
    if method == "ts":
        sample = lambda: rng.integers(0, 4, core.num_rows)  # noqa: E731
    else:
        sample = lambda: rng.uniform(-1, 1, (core.num_rows, 2))  # noqa: E731
    t0 = time.perf_counter()
    for _ in range(decisions):
        core.step(sample())
    return core.num_rows * decisions / (time.perf_counter() - t0)


def ppo_steps_per_s(method: str, steps: int) -> float:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from policies.vec import HerdingVecEnv

    hp = default_hyperparameters(method)
    torch.set_num_threads(hp.torch_threads)
    core = BatchedHerding(preset("paper"), lambda c: make_decision_model(method, c), hp.worlds)
    env = VecNormalize(HerdingVecEnv(core), norm_obs=False, gamma=hp.gamma)
    model = PPO("MlpPolicy", env, n_steps=hp.n_steps, batch_size=hp.batch_size,
                n_epochs=hp.n_epochs, learning_rate=hp.learning_rate, gamma=hp.gamma,
                policy_kwargs={"net_arch": [hp.hidden] * hp.layers}, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(steps)
    return model.num_timesteps / (time.perf_counter() - t0)


def decision_latency(name: str) -> tuple[float, float, float]:
    """(load s, median decision ms, p99 decision ms) of a shipped agent, one world."""
    from herding.world import reset

    t0 = time.perf_counter()
    ctrl = HybridController.load(name)
    load = time.perf_counter() - t0
    cfg = preset("paper")
    state = reset(cfg, [0])
    ctrl.reset(state, cfg, 0)
    assert ctrl.model is not None
    times = []
    for k in range(400):
        state = type(state)(**{**state.__dict__, "frame": np.array([k * 20])})
        t = time.perf_counter()
        ctrl.act(state, cfg, 0)  # a decision is due every call
        times.append(time.perf_counter() - t)
    ms = np.array(times[20:]) * 1e3
    return load, float(np.median(ms)), float(np.percentile(ms, 99))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200_000, help="PPO steps per method")
    args = parser.parse_args()
    for method in ("ts", "ad"):
        hp = default_hyperparameters(method)
        env = env_steps_per_s(method, hp.worlds, 40)
        ppo = ppo_steps_per_s(method, args.steps)
        print(f"{method}: env alone {env:,.0f} steps/s; PPO training {ppo:,.0f} steps/s "
              f"({2 * hp.worlds} rows, batch {hp.batch_size}, {hp.n_epochs} epochs)", flush=True)
    for name in ("ts", "ad"):
        if not (TRAINED / f"{name}.zip").exists():
            print(f"{name}: no shipped agent in {TRAINED}")
            continue
        load, med, p99 = decision_latency(name)
        print(f"{name}: loads in {load:.2f} s; one decision for one world: median {med:.3f} ms, "
              f"p99 {p99:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
