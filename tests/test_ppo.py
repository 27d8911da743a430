"""PPO: GAE, distributions, normalisation, loss gradient, KL stop, seed/hparam vmap, resume, and CartPole solved."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from learners.checkpoint import Checkpointer
from learners.networks.policies import Policy, make_ppo_networks
from learners.ppo import PPOConfig, RunningStats, compute_ppo_loss, gae, make_inference_fn, make_train
from learners.rl_eval import episode_returns
from tasks.rl import make
from tests.conftest import central_fd


def test_gae_matches_reference_loop():
    rng = np.random.default_rng(0)
    T, N, g, lam = 7, 3, 0.9, 0.8
    r, v, d = rng.normal(size=(T, N)), rng.normal(size=(T, N)), (rng.random((T, N)) < 0.3).astype(float)
    last = rng.normal(size=N)
    adv_ref = np.zeros((T, N))
    running, next_v = np.zeros(N), last
    for t in reversed(range(T)):
        delta = r[t] + g * next_v * (1 - d[t]) - v[t]
        running = delta + g * lam * (1 - d[t]) * running
        adv_ref[t], next_v = running, v[t]
    adv, target = gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(d), jnp.asarray(last), g, lam)
    np.testing.assert_allclose(adv, adv_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(target, adv_ref + v, rtol=1e-5, atol=1e-6)


def test_distributions_match_scipy():
    mean, log_std = jnp.array([[0.3, -1.0]]), jnp.array([0.2, -0.5])
    a = jnp.array([[0.1, 0.4]])
    g = Policy(discrete=False)
    ref = scipy.stats.norm(np.asarray(mean), np.exp(np.asarray(log_std)))
    np.testing.assert_allclose(g.log_prob((mean, log_std), a), ref.logpdf(np.asarray(a)).sum(-1), rtol=1e-5)
    np.testing.assert_allclose(g.entropy((mean, log_std)), ref.entropy().sum(-1), rtol=1e-5)
    logits = jnp.array([[1.0, 0.0, -2.0]])
    c = Policy(discrete=True)
    p = np.exp(logits[0]) / np.exp(logits[0]).sum()
    np.testing.assert_allclose(c.log_prob(logits, jnp.array([2])), np.log(p[2]), rtol=1e-5)
    np.testing.assert_allclose(c.entropy(logits), -(p * np.log(p)).sum(), rtol=1e-5)


def test_running_stats_equal_batch_statistics():
    x = np.random.default_rng(1).normal(3.0, 2.0, size=(300, 4))
    s = RunningStats.create(4)
    for chunk in np.split(x, 3):
        s = s.update(jnp.asarray(chunk))
    np.testing.assert_allclose(s.mean, x.mean(0), rtol=1e-3)
    np.testing.assert_allclose(s.var, x.var(0), rtol=1e-3)


def test_loss_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        actor, critic, policy = make_ppo_networks(2, False, (4,), (4,))
        obs0 = jnp.zeros(4)
        params = {"actor": actor.init(jax.random.PRNGKey(0), obs0), "critic": critic.init(jax.random.PRNGKey(1), obs0)}
        rng = np.random.default_rng(0)
        batch = {"obs": rng.normal(size=(16, 4)), "action": rng.normal(size=(16, 2)), "logp": rng.normal(size=16) - 2,
                 "value": rng.normal(size=16), "adv": rng.normal(size=16), "target": rng.normal(size=16)}
        kw = dict(actor=actor, critic=critic, policy=policy, clip_eps=0.2, vf_coef=0.5, ent_coef=0.01)

        def f(log_std):
            p = {**params, "actor": {"params": {**params["actor"]["params"], "log_std": jnp.asarray(log_std)}}}
            return compute_ppo_loss(p, batch, **kw)[0]

        x0 = np.array([-0.3, 0.2])
        np.testing.assert_allclose(jax.grad(f)(jnp.asarray(x0)), central_fd(f, x0, 1e-6), rtol=1e-5, atol=1e-8)


def test_kl_early_stop_and_hparam_vmap():
    env = make("cartpole")
    cfg = PPOConfig(num_envs=4, num_steps=16, total_timesteps=128, update_epochs=4, num_minibatches=2)
    stop = make_train(PPOConfig(**{**cfg.__dict__, "target_kl": 0.0}), env)
    _, m = jax.jit(stop.train)(jax.random.PRNGKey(0))
    assert np.all(np.asarray(m["epochs_run"]) == 1)  # the first epoch always runs
    # two learning rates as one program; lr = 0 leaves the actor where it started
    ppo = make_train(cfg, env)
    hp = jax.tree.map(lambda v: jnp.stack([v, v]), ppo.hparams)
    hp["lr"] = jnp.array([0.0, 1e-2])
    ts, m = jax.jit(jax.vmap(ppo.train, in_axes=(None, 0)))(jax.random.PRNGKey(0), hp)
    p0 = ppo.init(jax.random.PRNGKey(0)).params["actor"]
    moved = [float(sum(jnp.abs(a[i] - b).sum() for a, b in zip(jax.tree.leaves(ts.params["actor"]),
                                                                 jax.tree.leaves(p0), strict=True)))
             for i in range(2)]
    assert moved[0] == 0.0 and moved[1] > 0.0
    assert m["episode_return"].shape == (2, cfg.num_updates)
    assert np.all(np.asarray(m["epochs_run"]) == 4)


def test_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    env = make("cartpole")
    ppo = make_train(PPOConfig(num_envs=4, num_steps=16, total_timesteps=64 * 6), env)
    ref, _ = ppo.run(jax.random.PRNGKey(3), chunk=2)
    assert ppo._iterate_jit._cache_size() == 1  # no retrace between chunks (weak types, shardings)

    class Killed(Exception):
        pass

    def die(step, rec):
        if step >= 64 * 4:
            raise Killed

    ck = Checkpointer(tmp_path / "ck", every=2)
    with pytest.raises(Killed):
        ppo.run(jax.random.PRNGKey(3), chunk=2, progress_fn=die, checkpointer=ck)
    assert ck.latest() == 4
    ts, hist = ppo.run(jax.random.PRNGKey(3), chunk=2, checkpointer=Checkpointer(tmp_path / "ck", every=2))
    assert len(hist) == 3
    for a, b in zip(jax.tree.leaves(ts.params), jax.tree.leaves(ref.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def test_ppo_solves_cartpole():
    env = make("cartpole")
    ppo = make_train(PPOConfig(num_envs=4, num_steps=128, total_timesteps=300_000), env)
    ts, m = jax.jit(ppo.train)(jax.random.PRNGKey(0))
    policy = make_inference_fn(ppo)(ts.params, ts.obs_stats)
    returns, _ = jax.jit(lambda k: episode_returns(env, policy, k, env.max_steps))(
        jax.random.split(jax.random.PRNGKey(1), 8))
    assert float(returns.mean()) >= 475.0, returns  # CartPole-v1's "solved" threshold
