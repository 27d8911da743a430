"""PPO against Brax's PPO, piece by piece (docs/ppo_vs_brax.md): the tanh-squashed normal, GAE over segments
with truncation masking, advantages recomputed with the current critic, and a critic that is free to reach
large returns (no value or gradient clipping)."""

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
from flax import struct

from learners.networks.policies import Policy, make_ppo_networks
from learners.ppo import LEGACY, PPOConfig, compute_ppo_loss, gae, legacy_config, make_train, segment_gae


def test_tanh_normal_matches_brax_distribution():
    from brax.training.distribution import NormalTanhDistribution

    actor, _, policy = make_ppo_networks(2, False, (8,), (8,), "swish", distribution="tanh_normal",
                                         weight_init="lecun_uniform")
    obs = jax.random.normal(jax.random.PRNGKey(0), (5, 3))
    params = actor.init(jax.random.PRNGKey(1), obs[0])
    loc, log_std = actor.apply(params, obs)
    # the std is state-dependent: softplus of the torso's second half, plus Brax's min_std
    assert loc.shape == log_std.shape == (5, 2) and float(jnp.ptp(log_std[:, 0])) > 0
    logits = jnp.concatenate([loc, jnp.log(jnp.expm1(jnp.exp(log_std) - 1e-3))], -1)  # inverse of softplus + min
    brax = NormalTanhDistribution(event_size=2)
    a = policy.sample((loc, log_std), jax.random.PRNGKey(2))
    np.testing.assert_allclose(policy.log_prob((loc, log_std), a), brax.log_prob(logits, a), rtol=1e-4, atol=1e-4)
    k = jax.random.PRNGKey(3)
    np.testing.assert_allclose(policy.entropy((loc, log_std), k), brax.entropy(logits, k), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(policy.postprocess(a), jnp.tanh(a), rtol=1e-6)
    np.testing.assert_allclose(policy.postprocess(policy.mode((loc, log_std))), brax.mode(logits), rtol=1e-5)
    # change of variables against scipy: log p(tanh⁻¹ y) − log(1 − y²)
    y = np.tanh(np.asarray(a))
    ref = scipy.stats.norm(np.asarray(loc), np.exp(np.asarray(log_std))).logpdf(np.asarray(a)) - np.log1p(-y**2)
    np.testing.assert_allclose(policy.log_prob((loc, log_std), a), ref.sum(-1), rtol=1e-3, atol=1e-3)
    # the old head: state-independent log-std, clipped actions
    old = Policy(False, "normal")
    assert float(old.postprocess(jnp.array([3.0]))[0]) == 1.0


def test_segment_gae_matches_brax_compute_gae():
    from brax.training.agents.ppo.losses import compute_gae

    rng = np.random.default_rng(0)
    T, B, g, lam = 6, 4, 0.97, 0.95
    trunc = (rng.random((T, B)) < 0.15).astype(np.float32)
    term = (rng.random((T, B)) < 0.15).astype(np.float32) * (1 - trunc)
    r, v, boot = rng.normal(size=(T, B)), rng.normal(size=(T, B)), rng.normal(size=B)
    args = [jnp.asarray(x, jnp.float32) for x in (trunc, term, r, v, boot)]
    vs_ref, adv_ref = compute_gae(*args, lambda_=lam, discount=g)
    vs, adv = segment_gae(*args, g, lam, advantage="brax")
    np.testing.assert_allclose(vs, vs_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(adv, adv_ref, rtol=1e-5, atol=1e-5)
    assert np.all(np.asarray(adv)[trunc > 0] == 0.0)  # a truncated step is masked out
    # "gae" advantages with no truncations are the classic GAE of `gae` (dones cut bootstrap and accumulation)
    done = np.maximum(term, trunc)
    vs, adv = segment_gae(jnp.zeros((T, B)), jnp.asarray(done), *args[2:], g, lam, advantage="gae")
    adv_old, target_old = gae(*(jnp.asarray(x) for x in (r, v, done, boot)), g, lam)
    np.testing.assert_allclose(adv, adv_old, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(vs, target_old, rtol=1e-5, atol=1e-5)


def test_recomputed_gae_equals_precomputed_before_any_update():
    """Brax recomputes targets and advantages in the loss with the current critic; with the rollout's critic the
    loss and its gradient equal those of the once-per-rollout advantages."""
    actor, critic, policy = make_ppo_networks(1, False, (8,), (8,), distribution="tanh_normal")
    rng = np.random.default_rng(1)
    S, L, n_obs = 6, 5, 3
    params = {"actor": actor.init(jax.random.PRNGKey(0), jnp.zeros(n_obs)),
              "critic": critic.init(jax.random.PRNGKey(1), jnp.zeros(n_obs))}
    seg = {"obs": rng.normal(size=(S, L, n_obs)), "next_obs": rng.normal(size=(S, n_obs)),
           "action": rng.normal(size=(S, L, 1)),
           "logp": rng.normal(size=(S, L)) - 1, "reward": rng.normal(size=(S, L)),
           "termination": (rng.random((S, L)) < 0.2) * 1.0, "truncation": (rng.random((S, L)) < 0.1) * 1.0}
    seg = {k: jnp.asarray(v, jnp.float32) for k, v in seg.items()}
    seg["termination"] = seg["termination"] * (1 - seg["truncation"])
    seg["value"] = critic.apply(params["critic"], seg["obs"])
    kw = dict(actor=actor, critic=critic, policy=policy, clip_eps=0.3, vf_coef=0.5, ent_coef=0.01)
    gkw = {"gamma": 0.97, "lam": 0.95, "advantage": "brax"}
    key = jax.random.PRNGKey(5)
    sw = lambda x: jnp.swapaxes(x, 0, 1)
    target, adv = segment_gae(sw(seg["truncation"]), sw(seg["termination"]), sw(seg["reward"]), sw(seg["value"]),
                              critic.apply(params["critic"], seg["next_obs"]), 0.97, 0.95, advantage="brax")
    flat = {k: seg[k].reshape((S * L,) + seg[k].shape[2:]) for k in ("obs", "action", "logp", "value")}
    flat["adv"], flat["target"] = sw(adv).reshape(-1), sw(target).reshape(-1)
    (l1, _), g1 = jax.value_and_grad(compute_ppo_loss, has_aux=True)(params, seg, key, gae_kw=gkw, **kw)
    (l2, _), g2 = jax.value_and_grad(compute_ppo_loss, has_aux=True)(params, flat, key, **kw)
    np.testing.assert_allclose(l1, l2, rtol=1e-5)
    # the gradients differ only through the critic's bootstrap, which Brax stops: equal here
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@struct.dataclass
class _State:
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    t: jax.Array
    info: dict


class _Alive:
    """Reward 1 every step, a 100-step time limit, random observations: V = Σγ^t · reward_scale."""

    observation_size, action_size = 3, 1

    def reset(self, key):
        z = jnp.zeros(())
        return _State(jax.random.normal(key, (3,)), z, z, z, {"truncation": z, "key": key})

    def step(self, s, action):
        key, k = jax.random.split(s.info["key"])
        t = s.t + 1
        end = (t >= 100).astype(jnp.float32)
        return _State(jax.random.normal(k, (3,)), jnp.ones(()), end, t, {"truncation": end, "key": key})


def _critic_mean(cfg):
    ppo = make_train(cfg, _Alive())
    ts, _ = jax.jit(ppo.train)(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (256, 3))
    return float(ppo.critic.apply(ts.params["critic"], ppo._normalize(ts.obs_stats, obs)).mean())


def test_critic_reaches_large_returns_without_value_and_gradient_clipping():
    """With Brax's reward scaling 10 and γ = 0.97 the values are 10 / 0.03 ≈ 333 (no time in the observation; time
    limits masked by the new defaults, bootstrapped by the earlier ones). Value clipping at ±clip_eps around the
    rollout's values and a 0.5 gradient-norm clip (the earlier defaults) hold the critic far below that, which
    starves the policy gradient of a baseline."""
    kw = dict(num_envs=8, num_steps=20, total_timesteps=8 * 20 * 12, num_minibatches=4, update_epochs=4,
              gamma=0.97, reward_scale=10.0, lr=1e-2, unroll_length=5)
    assert PPOConfig().clip_value is False and PPOConfig().max_grad_norm is None
    new = _critic_mean(PPOConfig(**kw))
    old = _critic_mean(legacy_config(**kw))
    assert new > 100.0, new  # 131 when written
    assert old < 50.0, old  # 23 when written: the earlier behaviour, kept by name (LEGACY) for published results
    assert LEGACY["clip_value"] and LEGACY["max_grad_norm"] == 0.5


def test_time_limits_are_masked_by_default_as_brax():
    """Brax's `compute_gae` masks a time-limit ending (bootstrap_on_timeout=False): the truncated step carries no
    δ and no advantage and cuts the accumulation, and its reward is not topped up with γ V(final obs). On reacher
    (every episode ends at its time limit) the earlier bootstrapping learned slower (docs/ppo_vs_brax.md); the
    earlier behaviour stays by name for the published results."""
    assert PPOConfig().truncation == "mask" and LEGACY["truncation"] == "bootstrap"
    from learners.qppo import thesis_ppo

    assert thesis_ppo().truncation == "bootstrap"  # Q-PPO's Table V settings keep the published behaviour
    kw = dict(num_envs=2, num_steps=150, total_timesteps=300, num_minibatches=2, unroll_length=50, gamma=0.97,
              reward_scale=10.0)
    for cfg in (PPOConfig(**kw), PPOConfig(**kw, truncation="bootstrap")):
        ppo = make_train(cfg, _Alive())
        ts = ppo.init(jax.random.PRNGKey(0))
        _, traj = ppo.rollout(ts, ppo.hparams)
        seg = ppo.segments(traj)
        trunc = np.asarray(traj["truncation"])
        assert trunc.sum() == 2  # one time-limit ending per environment, at step 100
        if cfg.truncation == "mask":
            np.testing.assert_array_equal(traj["reward"], traj["raw_reward"])  # no γ V(final obs) added
            assert float(seg["truncation"].sum()) == 2 and float(seg["termination"].sum()) == 0
            values = ppo.critic.apply(ts.params["critic"], ppo._normalize(ts.obs_stats, seg["obs"]))  # (S, L)
            sw = lambda x: jnp.swapaxes(x, 0, 1)
            _, adv = segment_gae(sw(seg["truncation"]), sw(seg["termination"]), sw(seg["reward"]), sw(values),
                                 jnp.zeros(values.shape[0]), 0.97, 0.95)
            assert np.all(np.asarray(sw(adv))[np.asarray(seg["truncation"]) > 0] == 0.0)
        else:  # the earlier behaviour: the truncated step's reward carries γ V(final obs) and ends the episode
            boot = np.asarray(traj["reward"] - traj["raw_reward"])
            assert np.all(boot[trunc == 0] == 0) and np.all(boot[trunc > 0] != 0)
            assert float(seg["truncation"].sum()) == 0 and float(seg["termination"].sum()) == 2
