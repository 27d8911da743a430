"""Q-PPO's pieces: replay buffer, Polyak target, Q advantage, the legacy variant's imagination; short CartPole
trainings. The thesis's rules (Table V) are in test_qppo_thesis.py."""

import jax
import jax.numpy as jnp
import numpy as np

from learners.ppo import PPOConfig
from learners.qppo import ReplayBuffer, legacy_config, make_train, polyak_update, q_advantage
from tasks.rl import make


def test_buffer_appends_then_overwrites_random_entries():
    buf = ReplayBuffer.create(10, {"x": jnp.zeros(())})
    buf = buf.add({"x": jnp.arange(1.0, 8.0)}, jax.random.PRNGKey(0))
    assert int(buf.size) == 7 and np.array_equal(buf.data["x"][:7], np.arange(1, 8))
    buf = buf.add({"x": jnp.array([8.0, 9.0, 10.0])}, jax.random.PRNGKey(1))
    assert int(buf.size) == 10 and np.array_equal(np.sort(buf.data["x"]), np.arange(1, 11))
    buf = buf.add({"x": jnp.array([100.0, 200.0])}, jax.random.PRNGKey(2))
    x = np.asarray(buf.data["x"])
    new = np.isin(x, [100.0, 200.0]).sum()
    assert int(buf.size) == 10 and 1 <= new <= 2 and np.isin(x, np.arange(1, 11)).sum() == 10 - new
    s = buf.sample(jax.random.PRNGKey(3), 50)["x"]
    assert np.all(np.isin(np.asarray(s), x))


def test_polyak_update():
    t, o = {"w": jnp.ones(3)}, {"w": jnp.zeros(3)}
    np.testing.assert_allclose(polyak_update(t, o, 0.995)["w"], 0.995)


def test_q_advantage_matches_reference_loop():
    rng = np.random.default_rng(0)
    T, N, g, lam = 6, 2, 0.9, 0.8
    q, v, d = rng.normal(size=(T, N)), rng.normal(size=(T, N)), (rng.random((T, N)) < 0.3).astype(float)
    ref, run = np.zeros((T, N)), np.zeros(N)
    for t in reversed(range(T)):
        run = (q[t] - v[t]) + g * lam * (1 - d[t]) * run
        ref[t] = run
    np.testing.assert_allclose(q_advantage(jnp.asarray(q), jnp.asarray(v), jnp.asarray(d), g, lam), ref,
                               rtol=1e-5, atol=1e-6)


def _tiny(total):
    ppo = PPOConfig(num_envs=4, num_steps=128, total_timesteps=total, update_epochs=4, num_minibatches=4)
    return legacy_config(ppo=ppo, buffer_size=4096, batch=64, q_steps=10, model_steps=10, n_imagined=8,
                      imagine_steps=4, q_hidden=(32, 32), model_hidden=(32, 32))


def test_imagination_follows_the_model_and_policy():
    q = make_train(_tiny(512), make("cartpole"))
    qs = jax.jit(q.init)(jax.random.PRNGKey(0))
    qs, _ = jax.jit(q.update)(qs)  # fills the buffer from a real rollout
    imag = jax.jit(q.imagine)(qs, jax.random.PRNGKey(1), qs.base.obs_stats)
    assert imag["obs"].shape == (4, 8, 4) and imag["action"].shape == (4, 8)
    np.testing.assert_allclose(imag["next_obs"][:-1], imag["obs"][1:])
    nxt, r = q.predict(qs.model_params, imag["obs"], imag["action"])
    np.testing.assert_allclose(nxt, imag["next_obs"], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(r, imag["reward"], rtol=1e-5, atol=1e-6)
    assert int(qs.buffer.size) == 512 + 4 * 8  # real transitions then imagined ones


def test_legacy_qppo_improves_cartpole():
    ppo = PPOConfig(num_envs=4, num_steps=128, total_timesteps=40_960, update_epochs=4, num_minibatches=4)
    q = make_train(legacy_config(ppo=ppo, buffer_size=20_000, batch=128), make("cartpole"))
    _, m = jax.jit(q.train)(jax.random.PRNGKey(0))
    r = np.asarray(m["episode_return"])
    assert np.all(np.isfinite(np.asarray(m["q_loss"]))) and np.all(np.isfinite(np.asarray(m["model_loss"])))
    assert r[-5:].mean() > 3 * r[:3].mean(), r
