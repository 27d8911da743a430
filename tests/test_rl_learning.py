"""Learning guarded in the default suite: a short training run of the environment's default PPO on each
environment that learns within a minute or two on a 2-core CPU. The thesis's laparoscope learns here on shorter
episodes; the shaped laparoscope and the cars need millions of steps and stay in `tests/test_rl_slow.py`
(`pytest -m slow`)."""

import dataclasses

import jax
import numpy as np
import pytest

from exolab.rl import DEFAULTS
from learners.ppo import make_inference_fn, make_train
from learners.rl_eval import episode_returns
from tasks.rl import make
from tasks.rl.fes_arm_model import FitConfig, fit_arm_model


def _env(name):
    if name == "fes_reach_model":  # the study's protocol: PPO trains on an arm model fitted to recorded ramps
        return make(name, arm_model=fit_arm_model(jax.random.PRNGKey(0), FitConfig(duration_s=600.0))[0])
    return make(name)


def _greedy(ppo, env, limit, n=10):
    """ts -> the greedy policy's returns (n,) on n fresh episodes; compiled once, the parameters as arguments."""
    keys = jax.random.split(jax.random.PRNGKey(1), n)
    run = jax.jit(lambda params, stats: episode_returns(env, make_inference_fn(ppo)(params, stats), keys, limit)[0])
    return lambda ts: np.asarray(run(ts.params, ts.obs_stats))


def test_ppo_learns_mountaincar():
    """The sparse-reward car: an untrained policy never reaches the flag (return −200); the trained greedy policy
    must on most episodes."""
    env = make("mountaincar")
    ppo = make_train(DEFAULTS["mountaincar"], env)
    ts, _ = jax.jit(ppo.train)(jax.random.PRNGKey(0))
    rets = _greedy(ppo, env, env.max_steps)(ts)
    assert (rets > -200.0).mean() >= 0.8, rets


@pytest.mark.parametrize("name", ["fes_reach", "fes_reach_model"])
def test_ppo_learns_fes_reach_at_the_studys_budget(name):
    """The FES elbow at the study's 45,000 steps (on the MJX arm itself, and on the learned arm model as the study
    trained): the greedy policy's return on fresh episodes exceeds the untrained policy's by 80 % of its size (seed
    0 measured −56 → −0.7 on the MJX arm and −23 → −2.2 on the learned model)."""
    env = _env(name)
    ppo = make_train(DEFAULTS["fes"], env)
    key = jax.random.PRNGKey(0)
    greedy = _greedy(ppo, env, env.episode_steps)
    before = greedy(ppo.init(key))
    ts, _ = jax.jit(ppo.train)(key)
    after = greedy(ts)
    assert after.mean() > before.mean() + 0.8 * abs(before.mean()), (before, after)


def test_ppo_learns_the_thesis_laparoscope_on_short_episodes():
    """The thesis's laparoscope (eq. 3.1.2, no early termination) on 300-step episodes, 64 environments, 60,000
    steps: the greedy policy must hold the tip on its targets (200 a step inside 15 mm). Seed 0 measured −7.7 →
    1107 (seed 1: −0.3 → 503); an untrained policy scores at most 44 on any of the 16 episodes."""
    env = make("lap_reach", episode_steps=300)
    ppo = make_train(dataclasses.replace(DEFAULTS["lap_reach"], num_envs=64, total_timesteps=60_000), env)
    key = jax.random.PRNGKey(0)
    greedy = _greedy(ppo, env, env.episode_steps, n=16)
    before = greedy(ppo.init(key))
    ts, _ = jax.jit(ppo.train)(key)
    after = greedy(ts)
    assert before.mean() < 50.0 and after.mean() > 200.0, (before, after)
