"""Q-PPO (the thesis): PPO whose advantage comes from a learned Q-critic, plus imagined rollouts of a learned model.

Per iteration, after PPO's vectorised rollout (`learners.ppo.PPO.rollout`):
1. the real transitions go into a fixed-size replay buffer (`ReplayBuffer`; once full, new entries overwrite
   random ones);
2. a dynamics model (MLP, MSE on the next observation and the reward) trains on buffer minibatches;
3. `n_imagined` partial trajectories of up to `imagine_steps` steps start from visited states and follow the
   current policy through the model; their transitions join the buffer and the PPO batch;
4. Q(s, a) trains on buffer minibatches towards r + γ(1 − terminal)·Q_target(s', a'), a' from the current
   policy, with a Polyak-averaged target network (ρ = `polyak`);
5. the advantage is Σ_l (γλ)^l (Q(s_{t+l}, a_{t+l}) − V(s_{t+l})) within each episode, and PPO's clipped
   surrogate and value loss train the policy and V on it (KL early stop, decaying clip ratio).
`QPPOConfig()` holds the thesis's Table V (as the issue states it): 3×256 policy/value and 3×128 Q/model
networks, γ = 0.99, λ = 0.95, clip 0.1 decreasing, 5 trajectories of 1400 interactions per iteration,
1000 iterations, epochs 30 (policy/value) / 30 (Q) / 15 (model) / 5, KL early stop from 100 decreasing.
Where the issue gives no number (learning rates, buffer size, final clip and KL values) the value is ours.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax
from flax import struct

from learners.networks.policies import MLP
from learners.ppo import PPO, PPOConfig, TrainState, legacy_config, run_loop


@dataclasses.dataclass(frozen=True)
class QPPOConfig:
    ppo: PPOConfig = legacy_config(  # the PPO behaviour its published results were produced with
        num_envs=5, num_steps=1400, total_timesteps=1000 * 5 * 1400, update_epochs=30, num_minibatches=4,
        gamma=0.99, gae_lambda=0.95, clip_eps=0.1, clip_eps_final=0.02, target_kl=100.0, target_kl_final=0.02,
        lr=3e-4, ent_coef=0.0, clip_value=False, actor_hidden=(256, 256, 256), critic_hidden=(256, 256, 256))
    q_hidden: tuple[int, ...] = (128, 128, 128)
    model_hidden: tuple[int, ...] = (128, 128, 128)
    q_lr: float = 1e-3
    model_lr: float = 1e-3
    q_steps: int = 30  # minibatch steps per iteration
    model_steps: int = 15
    batch: int = 256  # Q / model minibatch size
    buffer_size: int = 100_000
    polyak: float = 0.995
    n_imagined: int = 20
    imagine_steps: int = 8


@struct.dataclass
class ReplayBuffer:
    """Fixed-size transition storage (capacity, ...) that jits: obs, action, reward, next_obs, terminal."""

    data: dict
    size: jax.Array

    @classmethod
    def create(cls, capacity: int, example: dict) -> ReplayBuffer:
        return cls(jax.tree.map(lambda x: jnp.zeros((capacity,) + x.shape, x.dtype), example),
                   jnp.zeros((), jnp.int32))

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]

    def add(self, batch: dict, key: jax.Array) -> ReplayBuffer:
        """Append batch (n, ...); where the buffer is full, overwrite random entries instead."""
        n = jax.tree.leaves(batch)[0].shape[0]
        slot = self.size + jnp.arange(n)
        idx = jnp.where(slot < self.capacity, slot, jax.random.randint(key, (n,), 0, self.capacity))
        data = jax.tree.map(lambda d, b: d.at[idx].set(b.astype(d.dtype)), self.data, batch)
        return ReplayBuffer(data, jnp.minimum(self.size + n, self.capacity))

    def sample(self, key: jax.Array, n: int) -> dict:
        idx = jax.random.randint(key, (n,), 0, jnp.maximum(self.size, 1))
        return jax.tree.map(lambda d: d[idx], self.data)


def polyak_update(target, online, rho: float):
    """ρ·target + (1 − ρ)·online, leaf by leaf."""
    return jax.tree.map(lambda t, o: rho * t + (1.0 - rho) * o, target, online)


def q_advantage(q, v, dones, gamma, lam):
    """Σ_l (γλ)^l (Q − V) over a (T, N) rollout, cut at episode ends (done)."""

    def step(adv, x):
        d, qv = x
        adv = qv + gamma * lam * (1.0 - d) * adv
        return adv, adv

    return jax.lax.scan(step, jnp.zeros_like(q[0]), (dones, q - v), reverse=True)[1]


@struct.dataclass
class QPPOState:
    base: TrainState
    q_params: dict
    q_target: dict
    q_opt: optax.OptState
    model_params: dict
    model_opt: optax.OptState
    buffer: ReplayBuffer


class QPPO:
    """The thesis's Q-PPO on `env`: `init`, `update`, `iterate`, `train` as in `learners.ppo.PPO`."""

    def __init__(self, config: QPPOConfig, env):
        self.config, self.env = config, env
        self.ppo = PPO(config.ppo, env)
        self.discrete = self.ppo.discrete
        # discrete: Q(s, ·) over all actions from obs; continuous: Q(s, a) on [obs, action]
        self.q_net = MLP(config.q_hidden, env.action_size if self.discrete else 1, "relu")
        self.model = MLP(config.model_hidden, env.observation_size + 1, "relu")
        self._q_tx, self._m_tx = optax.adam(config.q_lr), optax.adam(config.model_lr)
        self._init_jit = jax.jit(self.init)
        self._iterate_jit = jax.jit(self.iterate, static_argnums=1)

    @property
    def hparams(self) -> dict:
        return self.ppo.hparams

    def init(self, key: jax.Array) -> QPPOState:
        k_base, k_q, k_m = jax.random.split(key, 3)
        base = self.ppo.init(k_base)
        o, a = self.env.observation_size, self.env.action_size
        sa = jnp.zeros(o + a)
        q = self.q_net.init(k_q, jnp.zeros(o) if self.discrete else sa)
        m = self.model.init(k_m, sa)
        action = jnp.zeros((), jnp.int32) if self.discrete else jnp.zeros(a)
        ex = {"obs": jnp.zeros(o), "action": action, "reward": jnp.zeros(()), "next_obs": jnp.zeros(o),
              "terminal": jnp.zeros(())}
        return QPPOState(base, q, q, self._q_tx.init(q), m, self._m_tx.init(m),
                         ReplayBuffer.create(self.config.buffer_size, ex))

    def _env_action(self, a):
        """What the environment gets (and Q, the model and the buffer see): clipped, or the index."""
        return self.ppo.policy.postprocess(a)

    def _features(self, a):
        return jax.nn.one_hot(a, self.env.action_size) if self.discrete else a

    def q(self, params, obs, action):
        if self.discrete:
            qs = self.q_net.apply(params, obs)
            return jnp.take_along_axis(qs, action[..., None].astype(jnp.int32), -1)[..., 0]
        return self.q_net.apply(params, jnp.concatenate([obs, action], -1))[..., 0]

    def predict(self, params, obs, action):
        """Learned model: (next obs, reward) from normalised obs and an environment action."""
        out = self.model.apply(params, jnp.concatenate([obs, self._features(action)], -1))
        return obs + out[..., :-1], out[..., -1]

    def _act(self, params, obs, key):
        dist = self.ppo.actor.apply(params["actor"], obs)
        a = self.ppo.policy.sample(dist, key)
        return a, self.ppo.policy.log_prob(dist, a)

    def imagine(self, qs: QPPOState, key: jax.Array, stats):
        """`n_imagined` trajectories of `imagine_steps` through the model from buffer states (normalised obs).

        Returns traj (T_i, n, ...) with obs, action, logp, reward, next_obs, terminal (all 0: partial)."""
        c = self.config
        k0, key = jax.random.split(key)
        start = stats.normalize(qs.buffer.sample(k0, c.n_imagined)["obs"])
        params = qs.base.params

        def step(obs, k):
            a, logp = self._act(params, obs, k)
            nxt, r = self.predict(qs.model_params, obs, self._env_action(a))
            return nxt, {"obs": obs, "action": a, "logp": logp, "reward": r, "next_obs": nxt,
                         "terminal": jnp.zeros(c.n_imagined)}

        return jax.lax.scan(step, start, jax.random.split(key, c.imagine_steps))[1]

    def update(self, qs: QPPOState, hp: dict | None = None) -> tuple[QPPOState, dict]:
        c, ppo, pc = self.config, self.ppo, self.config.ppo
        hp = self.hparams if hp is None else hp
        ts = qs.base
        lr, clip_eps, kl_max = ppo.schedule(ts, hp)
        (env_state, key, ep_ret, last_ret), traj = ppo.rollout(ts, hp)
        stats = ts.obs_stats  # this iteration's normalisation throughout, as the rollout used
        key, k_buf, k_model, k_imag, k_buf2, k_q, k_epochs = jax.random.split(key, 7)
        flat = lambda x: x.reshape((pc.batch_size,) + x.shape[2:])
        real = {"obs": flat(traj["raw_obs"]), "action": self._env_action(flat(traj["action"])),
                "reward": flat(traj["raw_reward"]), "next_obs": flat(traj["raw_next_obs"]),
                "terminal": flat(traj["terminal"])}
        buffer = qs.buffer.add(real, k_buf)

        def model_step(carry, k):
            p, s = carry
            b = buffer.sample(k, c.batch)
            o, o2 = stats.normalize(b["obs"]), stats.normalize(b["next_obs"])

            def loss(p):
                nxt, r = self.predict(p, o, b["action"])
                return jnp.mean((nxt - o2) ** 2) + jnp.mean((r - b["reward"]) ** 2)

            val, g = jax.value_and_grad(loss)(p)
            u, s = self._m_tx.update(g, s, p)
            return (optax.apply_updates(p, u), s), val

        (m_params, m_opt), m_loss = jax.lax.scan(model_step, (qs.model_params, qs.model_opt),
                                                 jax.random.split(k_model, c.model_steps))
        qs = qs.replace(model_params=m_params)
        imag = self.imagine(qs, k_imag, stats)
        # imagined transitions are stored in raw units like the real ones
        raw = lambda x: x * jnp.sqrt(stats.var + 1e-8) + stats.mean
        iflat = lambda x: x.reshape((-1,) + x.shape[2:])
        buffer = buffer.add({"obs": raw(iflat(imag["obs"])), "action": self._env_action(iflat(imag["action"])),
                             "reward": iflat(imag["reward"]), "next_obs": raw(iflat(imag["next_obs"])),
                             "terminal": iflat(imag["terminal"])}, k_buf2)

        def q_step(carry, k):
            qp, qt, s = carry
            k_b, k_a = jax.random.split(k)
            b = buffer.sample(k_b, c.batch)
            o, o2 = stats.normalize(b["obs"]), stats.normalize(b["next_obs"])
            a2, _ = self._act(ts.params, o2, k_a)
            y = b["reward"] + hp["gamma"] * (1.0 - b["terminal"]) * self.q(qt, o2, self._env_action(a2))
            loss = lambda qp: jnp.mean((self.q(qp, o, b["action"]) - jax.lax.stop_gradient(y)) ** 2)
            val, g = jax.value_and_grad(loss)(qp)
            u, s = self._q_tx.update(g, s, qp)
            qp = optax.apply_updates(qp, u)
            return (qp, polyak_update(qt, qp, c.polyak), s), val

        (q_params, q_target, q_opt), q_loss = jax.lax.scan(q_step, (qs.q_params, qs.q_target, qs.q_opt),
                                                           jax.random.split(k_q, c.q_steps))
        v = lambda o: ppo.critic.apply(ts.params["critic"], o)
        adv = q_advantage(self.q(q_params, traj["obs"], self._env_action(traj["action"])), traj["value"],
                          traj["done"], hp["gamma"], hp["gae_lambda"])
        i_v = v(imag["obs"])
        i_adv = q_advantage(self.q(q_params, imag["obs"], self._env_action(imag["action"])), i_v,
                            jnp.zeros_like(i_v), hp["gamma"], hp["gae_lambda"])
        batch = {"obs": jnp.concatenate([flat(traj["obs"]), iflat(imag["obs"])]),
                 "action": jnp.concatenate([flat(traj["action"]), iflat(imag["action"])]),
                 "logp": jnp.concatenate([flat(traj["logp"]), iflat(imag["logp"])]),
                 "value": jnp.concatenate([flat(traj["value"]), iflat(i_v)]),
                 "adv": jnp.concatenate([adv.reshape(-1), i_adv.reshape(-1)])}
        batch["target"] = batch["adv"] + batch["value"]
        n = batch["adv"].shape[0] - batch["adv"].shape[0] % pc.num_minibatches
        batch = jax.tree.map(lambda x: x[:n], batch)
        params, opt_state, metrics = ppo.ppo_epochs(ts.params, ts.opt_state, batch, k_epochs, hp, lr, clip_eps,
                                                    kl_max, pc.update_epochs)
        metrics |= ppo.episode_metrics(ts, last_ret)
        metrics |= {"q_loss": q_loss.mean(), "model_loss": m_loss.mean()}
        if pc.normalize_obs:
            stats = stats.update(traj["raw_obs"].reshape((pc.batch_size, -1)))
        base = TrainState(params, opt_state, stats, env_state, key, ts.update + 1, ep_ret, last_ret)
        return QPPOState(base, q_params, q_target, q_opt, m_params, m_opt, buffer), metrics

    def iterate(self, qs: QPPOState, n: int, hp: dict | None = None):
        return jax.lax.scan(lambda s, _: self.update(s, hp), qs, None, length=n)

    def train(self, key: jax.Array, hp: dict | None = None):
        return self.iterate(self.init(key), self.config.ppo.num_updates, hp)

    def run(self, key: jax.Array, **kwargs):
        """The host loop `learners.ppo.run_loop` (progress, checkpoints, resume) on this learner."""
        return run_loop(self, key, **kwargs)

    num_updates = property(lambda self: self.config.ppo.num_updates)
    updates_done = staticmethod(lambda qs: int(qs.base.update))


def make_train(config: QPPOConfig, env) -> QPPO:
    return QPPO(config, env)


