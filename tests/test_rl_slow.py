"""Slow: training improves return on every environment (run on purpose: `pytest -m slow tests/test_rl_slow.py`)."""

import dataclasses

import jax
import numpy as np
import pytest

from exolab.rl import DEFAULTS
from learners.ppo import make_inference_fn, make_train
from learners.qppo import QPPOConfig
from learners.qppo import make_train as make_qppo
from learners.rl_eval import episode_returns
from tasks.rl import make
from tasks.rl.fes_arm_model import FitConfig, fit_arm_model

pytestmark = pytest.mark.slow

BUDGET = {"fes_reach_model": 45_000, "lap_reach_shaped": 2_000_000, "car_nav_shaped": 2_000_000, "cartpole": 100_000}
CONFIG = {"fes_reach_model": "fes", "lap_reach_shaped": "lap_reach_shaped", "car_nav_shaped": "car_nav_shaped",
          "cartpole": "cartpole"}


def _env(name):
    if name == "fes_reach_model":
        return make(name, arm_model=fit_arm_model(jax.random.PRNGKey(0), FitConfig(duration_s=600.0))[0])
    return make(name)


def _returns(metrics):
    r = np.asarray(metrics["episode_return"])
    r = r[np.isfinite(r)]
    n = max(1, len(r) // 10)
    return r[:n].mean(), r[-n:].mean()


# the shaped laparoscope and car (what these thresholds were set on); the thesis's variants are not yet guarded here.
# MountainCar and the FES reach learn in the default suite (tests/test_rl_learning.py)
@pytest.mark.parametrize("name", ["lap_reach_shaped", "car_nav_shaped"])
def test_ppo_improves_return(name):
    cfg = dataclasses.replace(DEFAULTS[CONFIG[name]], total_timesteps=BUDGET[name])
    env = _env(name)
    ppo = make_train(cfg, env)
    ts, m = jax.jit(ppo.train)(jax.random.PRNGKey(0))
    if name == "lap_reach_shaped":
        # only episodes that reach the target end early, so the returns of finished episodes are ~200 from the
        # first lucky reach on; the greedy policy must reach most new targets instead
        policy = make_inference_fn(ppo)(ts.params, ts.obs_stats)
        _, lengths = jax.jit(lambda k: episode_returns(env, policy, k, env.episode_steps))(
            jax.random.split(jax.random.PRNGKey(1), 10))
        assert int((lengths < env.episode_steps).sum()) >= 8, lengths
        return
    first, last = _returns(m)
    assert last > first + 0.1 * abs(first), (first, last)


@pytest.mark.parametrize("name", ["cartpole", "fes_reach_model"])
def test_qppo_improves_return(name):
    base = dataclasses.replace(DEFAULTS[CONFIG[name]], total_timesteps=BUDGET[name])
    _, m = jax.jit(make_qppo(QPPOConfig(ppo=base, buffer_size=20_000, batch=128), _env(name)).train)(
        jax.random.PRNGKey(0))
    first, last = _returns(m)
    assert last > first + 0.1 * abs(first), (first, last)
