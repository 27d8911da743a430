"""Q-PPO as the thesis defines it (§3.2.2 Algorithm 1, §3.2.3, Table V): one test per rule."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from learners.networks.policies import MLP, Critic
from learners.qppo import QPPOConfig, compute_value_loss, make_train, policy_kl, thesis_ppo
from tasks.rl.base import Env, State, count_step, episode_info


class Point(Env):
    """A 2-D point steered towards a target by velocity actions in [-1, 1]²; 16-step episodes."""

    observation_size, action_size, backend = 4, 2, "none"

    def reset(self, rng):
        obs = jax.random.uniform(rng, (4,), minval=-1.0, maxval=1.0)
        return State(None, obs, jnp.zeros(()), jnp.zeros(()), {}, episode_info())

    def step(self, state, action):
        pos = state.obs[:2] + 0.1 * jnp.clip(action, -1.0, 1.0)
        info, done = count_step(state.info, jnp.zeros((), bool), 16)
        return State(None, jnp.concatenate([pos, state.obs[2:]]), -jnp.linalg.norm(pos - state.obs[2:]), done,
                     state.metrics, info)


def _tiny(update_epochs=3, value_epochs=4, q_epochs=2, model_epochs=3, num_minibatches=2, batch=8, train_set=24):
    ppo = thesis_ppo(num_envs=2, num_steps=16, total_timesteps=4 * 32, update_epochs=update_epochs,
                     num_minibatches=num_minibatches, actor_hidden=(16,), critic_hidden=(16,))
    return QPPOConfig(ppo=ppo, value_epochs=value_epochs, q_epochs=q_epochs, model_epochs=model_epochs,
                      q_hidden=(16,), model_hidden=(16,), batch=batch, train_set=train_set, buffer_size=512,
                      n_imagined=2, imagine_steps=3)


def _adam_count(opt_state) -> int:
    """Updates an (optax) Adam state has taken."""
    counts = [s.count for s in jax.tree.leaves(opt_state, is_leaf=lambda s: isinstance(s, optax.ScaleByAdamState))
              if isinstance(s, optax.ScaleByAdamState)]
    assert len(counts) == 1
    return int(counts[0])


@pytest.fixture(scope="module")
def one_update():
    q = make_train(_tiny(), Point())
    qs0 = jax.jit(q.init)(jax.random.PRNGKey(0))
    qs1, m = jax.jit(q.update)(qs0)
    return q, qs0, qs1, m


def test_default_config_is_table_v():
    c = QPPOConfig()
    p = c.ppo
    assert c.variant == "thesis"
    assert (p.lr, p.anneal_lr, c.q_lr, c.model_lr) == (1e-3, True, 0.01, 1e-3)
    assert (p.update_epochs, c.value_epochs, c.model_epochs, c.q_epochs) == (30, 30, 15, 5)
    assert (p.clip_eps, p.clip_eps_final, p.target_kl, p.target_kl_final) == (0.1, 0.0, 100.0, 0.0)
    assert (p.gamma, p.gae_lambda, c.polyak) == (0.99, 0.95, 0.995)
    assert (p.num_envs, p.num_steps, p.num_updates, c.n_imagined, c.imagine_steps) == (5, 1400, 1000, 20, 8)
    assert (p.actor_hidden, p.critic_hidden, c.q_hidden, c.model_hidden) == ((256,) * 3,) * 2 + ((128,) * 3,) * 2
    assert p.ent_coef == 0.0


def test_schedules_fall_linearly_from_table_v_values():
    q = make_train(QPPOConfig(), Point())
    K = q.num_updates
    for k in (0, 1, 250, 500, 999):
        s = {n: float(v) for n, v in q.schedule(k).items()}
        left = 1.0 - k / K
        np.testing.assert_allclose([s["policy_lr"], s["value_lr"], s["clip_eps"], s["kl_max"]],
                                   [1e-3 * left, 1e-3 * left, 0.1 * left, 100.0 * left], rtol=1e-4)
        assert (s["q_lr"], s["model_lr"]) == (0.01, 1e-3)


def test_each_optimiser_steps_with_its_scheduled_learning_rate():
    """Adam's first step moves every parameter with a non-zero gradient by exactly the learning rate."""
    q = make_train(_tiny(1, 1, 1, 1, num_minibatches=1, batch=8, train_set=8), Point())
    init, update = jax.jit(q.init), jax.jit(q.update)
    def step(a, b):
        return max(float(jnp.max(jnp.abs(x - y))) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))

    for k in (0, 2):  # of 4 iterations
        qs0 = init(jax.random.PRNGKey(1))
        qs0 = qs0.replace(base=qs0.base.replace(update=jnp.asarray(k, jnp.int32)))  # iteration k, fresh Adam
        qs1, _ = update(qs0)
        left = 1.0 - k / q.num_updates
        np.testing.assert_allclose(step(qs1.base.params["actor"], qs0.base.params["actor"]), 1e-3 * left, rtol=1e-3)
        np.testing.assert_allclose(step(qs1.base.params["critic"], qs0.base.params["critic"]), 1e-3 * left,
                                   rtol=1e-3)
        np.testing.assert_allclose(step(qs1.q_params, qs0.q_params), 0.01, rtol=1e-3)
        np.testing.assert_allclose(step(qs1.model_params, qs0.model_params), 1e-3, rtol=1e-3)


def test_epoch_counts_are_honoured(one_update):
    """policy 3 / value 4 epochs of 2 minibatches; Q 2 / model 3 epochs over R_k = 24 in minibatches of 8."""
    _, _, qs, m = one_update
    assert _adam_count(qs.base.opt_state["actor"]) == 3 * 2 and float(m["epochs_run"]) == 3
    assert _adam_count(qs.base.opt_state["critic"]) == 4 * 2
    assert _adam_count(qs.q_opt) == 2 * 3
    assert _adam_count(qs.model_opt) == 3 * 3


def test_policy_is_a_tanh_mean_with_identity_covariance(one_update):
    q, qs0, qs1, _ = one_update
    leaves = jax.tree_util.tree_flatten_with_path(qs1.base.params["actor"])[0]
    assert not any("log_std" in jax.tree_util.keystr(path) for path, _ in leaves)  # no learned std
    obs = 100.0 * jax.random.normal(jax.random.PRNGKey(2), (64, 4))
    for params in (qs0.base.params["actor"], qs1.base.params["actor"]):
        mean, log_std = q.ppo.actor.apply(params, obs)
        raw = MLP((16,), 2, "tanh", 0.01).apply({"params": params["params"]["MLP_0"]}, obs)
        np.testing.assert_allclose(mean, jnp.tanh(raw), rtol=1e-6)
        assert np.all(np.abs(mean) <= 1.0) and np.all(np.asarray(log_std) == 0.0)
    dist = q.ppo.actor.apply(qs1.base.params["actor"], obs[:1])
    a = jax.vmap(lambda k: q.ppo.policy.sample(dist, k))(jax.random.split(jax.random.PRNGKey(3), 20_000))[:, 0]
    np.testing.assert_allclose(a.mean(0), dist[0][0], atol=0.03)
    np.testing.assert_allclose(a.std(0), 1.0, atol=0.03)


def test_kl_early_stopping_stops_once_the_threshold_is_exceeded(one_update):
    q, qs0, _, _ = one_update
    k_o, k_a, k_adv, k_ep = jax.random.split(jax.random.PRNGKey(4), 4)
    p0 = qs0.base.params["actor"]
    obs = jax.random.normal(k_o, (64, 4))
    dist = q.ppo.actor.apply(p0, obs)
    action = q.ppo.policy.sample(dist, k_a)
    batch = {"obs": obs, "action": action, "logp": q.ppo.policy.log_prob(dist, action),
             "adv": jax.random.normal(k_adv, (64,))}
    run = jax.jit(lambda kl_max, epochs: q.policy_epochs(p0, q._adam.init(p0), batch, k_ep, 0.05, 0.1, kl_max,
                                                         epochs), static_argnums=1)
    p_full, _, m = run(1e9, 8)
    kl = np.asarray(m["kl"])
    assert float(m["epochs_run"]) == 8 and np.all(np.isfinite(kl))
    # the KL is exact: ½‖Δμ‖² per state for identity covariance
    np.testing.assert_allclose(kl[-1], 0.5 * np.mean(np.sum((dist[0] - q.ppo.actor.apply(p_full, obs)[0]) ** 2, -1)),
                               rtol=1e-4)
    j = int(np.argmax(kl))
    assert j > 0 and kl[j] > kl[:j].max()
    p_stop, opt, m_stop = run(float(kl[j] + kl[:j].max()) / 2, 8)  # first exceeded after epoch j
    assert float(m_stop["epochs_run"]) == j + 1 and _adam_count(opt) == (j + 1) * 2
    p_ref, _, _ = run(1e9, j + 1)
    for a, b in zip(jax.tree.leaves(p_stop), jax.tree.leaves(p_ref), strict=True):
        np.testing.assert_array_equal(a, b)
    assert float(run(0.0, 8)[2]["epochs_run"]) == 1


def test_kl_of_categorical_and_gaussian_heads():
    lo, ln = jnp.log(jnp.array([0.5, 0.5])), jnp.log(jnp.array([0.9, 0.1]))
    np.testing.assert_allclose(policy_kl(True, lo, ln), 0.5 * np.log(0.5 / 0.9) + 0.5 * np.log(0.5 / 0.1), rtol=1e-6)
    z = jnp.zeros(2)
    np.testing.assert_allclose(policy_kl(False, (jnp.array([0.2, -0.4]), z), (jnp.array([-0.1, 0.0]), z)),
                               0.5 * (0.3**2 + 0.4**2), rtol=1e-6)


def test_value_loss_is_algorithm_1_step_10_by_hand():
    """V(s) = w·s: (1/N) Σ (V(s) − (r + γ(1 − d) V(s')))², the target held fixed in the gradient."""
    critic = Critic((), weight_init="lecun_uniform")
    params = critic.init(jax.random.PRNGKey(0), jnp.zeros(2))
    params = jax.tree.map(lambda x: x, params)
    params["params"]["MLP_0"]["Dense_0"] = {"kernel": jnp.array([[1.0], [2.0]]), "bias": jnp.zeros(1)}
    batch = {"obs": jnp.array([[1.0, 0.0], [0.0, 1.0]]), "next_obs": jnp.array([[0.0, 1.0], [1.0, 1.0]]),
             "reward": jnp.array([1.0, 2.0]), "terminal": jnp.array([0.0, 1.0])}
    # V(s) = [1, 2], V(s') = [2, 3]; targets [1 + 0.5·2, 2 + 0] = [2, 2]; errors [−1, 0]
    loss, _ = compute_value_loss(params, batch, critic=critic, gamma=0.5)
    np.testing.assert_allclose(loss, 0.5, rtol=1e-6)
    g = jax.grad(lambda p: compute_value_loss(p, batch, critic=critic, gamma=0.5)[0])(params)
    # semi-gradient: 2/N Σ (V − y) s = [−1, 0] (the full gradient through V(s') would be [−1, 0.5])
    np.testing.assert_allclose(g["params"]["MLP_0"]["Dense_0"]["kernel"][:, 0], [-1.0, 0.0], atol=1e-6)


def test_imagination_starts_from_each_trajectory(one_update):
    q, _, qs, _ = one_update
    T, N = 16, 2
    t, n = jnp.meshgrid(jnp.arange(T), jnp.arange(N), indexing="ij")
    obs = jnp.stack([t, n, t, n], -1).astype(jnp.float32)  # obs[t, n] = (t, n, t, n)
    seeds = np.asarray(q.seed_states(obs, jax.random.PRNGKey(5)))
    assert seeds.shape == (2 * N, 4) and np.array_equal(seeds[:, 1], np.tile(np.arange(N), 2))
    # one iteration stores its real transitions and n_imagined × imagine_steps per trajectory
    assert int(qs.buffer.size) == T * N + 2 * 3 * N


def test_legacy_variant_is_kept():
    from learners.qppo import legacy_config

    c = legacy_config()
    assert c.variant == "legacy" and (c.ppo.lr, c.q_lr, c.q_steps, c.model_steps) == (3e-4, 1e-3, 30, 15)
    assert c.ppo.distribution == "normal" and c.ppo.clip_value is False
    q = make_train(dataclasses.replace(c, q_hidden=(8,)), Point())
    assert "log_std" in q.ppo.actor.init(jax.random.PRNGKey(0), jnp.zeros(4))["params"]
