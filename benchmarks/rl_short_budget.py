"""Does an environment learn at a short PPO budget? The greedy return on fresh episodes before and after training,
per seed — how the budgets and thresholds of the default suite's learning tests (tests/test_rl_learning.py) were
chosen.

    python benchmarks/rl_short_budget.py lap_reach --steps 60000 --envs 64 --seeds 0,1 \
        --env-kwargs '{"episode_steps": 300}'
    python benchmarks/rl_short_budget.py car_nav --steps 120000 --envs 64 --seeds 0,1 --env-kwargs '{"n_obstacles": 0}'
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from exolab.rl import DEFAULTS
from learners.ppo import make_inference_fn, make_train
from learners.rl_eval import episode_returns
from tasks.rl import make


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("env", choices=("lap_reach", "lap_reach_shaped", "car_nav", "car_nav_shaped"))
    p.add_argument("--steps", type=int, default=60_000, help="environment steps of training")
    p.add_argument("--envs", type=int, default=64, help="parallel environments")
    p.add_argument("--seeds", default="0", help="comma-separated PRNG seeds")
    p.add_argument("--episodes", type=int, default=16, help="greedy evaluation episodes")
    p.add_argument("--env-kwargs", default="{}", help="JSON keyword arguments of the environment's constructor")
    a = p.parse_args()
    env = make(a.env, **json.loads(a.env_kwargs))
    ppo = make_train(dataclasses.replace(DEFAULTS[a.env], total_timesteps=a.steps, num_envs=a.envs), env)

    keys = jax.random.split(jax.random.PRNGKey(1), a.episodes)
    evaluate = jax.jit(lambda params, stats: episode_returns(env, make_inference_fn(ppo)(params, stats), keys,
                                                             env.episode_steps))  # compiled once for every call

    def greedy(ts):
        r, n = evaluate(ts.params, ts.obs_stats)
        return np.asarray(r), np.asarray(n)

    train = jax.jit(ppo.train)
    for seed in map(int, a.seeds.split(",")):
        t0 = time.perf_counter()
        key = jax.random.PRNGKey(seed)
        before, _ = greedy(ppo.init(key))
        ts, _ = jax.block_until_ready(train(key))
        after, length = greedy(ts)
        print(f"{a.env} {a.env_kwargs} seed {seed}, {a.steps:,} steps, {a.envs} envs: greedy return "
              f"{before.mean():.2f} (max {before.max():.2f}) before, {after.mean():.2f} (min {after.min():.2f}) after, "
              f"mean length {length.mean():.0f}; {time.perf_counter() - t0:.0f} s with compilation", flush=True)


if __name__ == "__main__":
    main()
