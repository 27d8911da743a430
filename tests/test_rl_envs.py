"""RL environments: Brax interface, jitted and vmapped reset/step, episode ends, the FES arm model."""

import brax.envs.base
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tasks.rl import ENVS, make
from tasks.rl.fes_arm_model import FitConfig, fit_arm_model, histories, protocol
from tasks.rl.fes_reach import FesReach

_ENVS = {}


def env_for(name):
    if name not in _ENVS:
        if name == "fes_reach_model":
            model, _ = fit_arm_model(jax.random.PRNGKey(0), FitConfig(duration_s=60.0, steps=200))
            _ENVS[name] = make(name, arm_model=model)
        else:
            _ENVS[name] = make(name)
    return _ENVS[name]


@pytest.mark.parametrize("name", ENVS)
def test_env_jits_under_vmap_and_ends_episodes(name):
    env = env_for(name)
    assert isinstance(env, brax.envs.base.Env)
    n, steps = 3, 12
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    assert s.obs.shape == (n, env.observation_size)
    if env.discrete:
        actions = jnp.zeros((steps, n), jnp.int32)
    else:
        actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, n, env.action_size), minval=-1, maxval=1)
    step = jax.jit(jax.vmap(env.step))
    for a in actions:
        s = step(s, a)
        assert s.obs.shape == (n, env.observation_size) and s.reward.shape == (n,) and s.done.shape == (n,)
        assert np.all(np.isfinite(s.obs)) and np.all(np.isfinite(s.reward))
    assert set(s.info) >= {"truncation"}


def test_time_limit_is_a_truncation():
    env = env_for("mountaincar")  # constant "no push" never reaches the flag in 200 steps
    s = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    for _ in range(env.max_steps):
        assert float(s.done) == 0.0
        s = step(s, jnp.int32(1))
    assert float(s.done) == 1.0 and float(s.info["truncation"]) == 1.0
    fes = FesReach(arm_model=env_for("fes_reach_model").arm_model, episode_steps=5)
    s = fes.reset(jax.random.PRNGKey(0))
    for _ in range(5):
        s = fes.step(s, jnp.zeros(2))
    assert float(s.done) == 1.0 and float(s.info["truncation"]) == 1.0 and int(s.info["step_count"]) == 5


def test_protocol_and_histories():
    pw = protocol(jax.random.PRNGKey(0), duration_s=60.0, dt=0.05)
    assert pw.shape == (1200, 2) and pw.min() >= 0 and pw.max() <= 400
    on = pw > 10.0
    assert on[:, 0].any() and on[:, 1].any() and (on[:, 0] & on[:, 1]).any()  # both, and co-contraction
    h = np.asarray(histories(jnp.asarray(pw), 0.05))
    first_on = int(np.argmax(on[:, 0]))
    assert h[first_on, 0] == 0.0 and h[first_on + 3, 0] == pytest.approx(0.15)
    assert np.all(h[~np.roll(on, 1, axis=0)] == 0.0)  # back to 0 after a step off


def test_arm_model_fits_the_mjx_arm():
    _, report = fit_arm_model(jax.random.PRNGKey(0), FitConfig(duration_s=120.0, steps=1500))
    assert report["n_samples"] == 2400
    assert report["val_rmse_deg"] < 0.5, report  # one-step angle error on the held-out 20 %

