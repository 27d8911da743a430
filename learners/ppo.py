"""PPO in the purejaxrl style: one pure, jittable `train(key, hp)` over a Brax-interface environment.

`make_train(config, env)` returns a `PPO` whose pieces are all pure:
  init(key) -> TrainState;  update(ts, hp) -> (ts, metrics) is one iteration (a `lax.scan` rollout of
  `num_envs` × `num_steps` transitions, GAE, `update_epochs` epochs of `num_minibatches` clipped-surrogate
  steps with KL early stopping, observation-statistics update);  train(key, hp) scans `update` over all
  iterations. `vmap` `train` over keys (seeds) and over `hp` (a dict of float hyper-parameters, see
  `PPO.hparams`) to run many trainings as one program. `run` is the host loop for one training: progress,
  orbax checkpoints and resume sit outside the compiled chunks, as in Brax's `ppo/train.py`.

Episodes end where the environment says (`state.done`); finished environments are reset with fresh keys.
Time-limit endings (`info["truncation"]`) are bootstrapped with V of the final observation.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from learners.networks.policies import make_ppo_networks


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    num_envs: int = 8
    num_steps: int = 128  # rollout length per environment per iteration
    total_timesteps: int = 500_000
    update_epochs: int = 4
    num_minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    clip_eps_final: float | None = None  # linear decay of the clip ratio to this (None: constant)
    clip_value: bool = True
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    lr: float = 2.5e-4
    anneal_lr: bool = True  # linear decay to 0
    target_kl: float | None = None  # stop an iteration's epochs once the epoch's mean KL exceeds it
    target_kl_final: float | None = None  # linear decay of the KL threshold to this
    normalize_obs: bool = True
    reward_scale: float = 1.0
    actor_hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    init_log_std: float = 0.0

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_updates(self) -> int:
        return max(1, self.total_timesteps // self.batch_size)

    def validate(self) -> None:
        if self.batch_size % self.num_minibatches:
            raise ValueError(f"num_envs × num_steps = {self.batch_size} is not divisible by "
                             f"num_minibatches = {self.num_minibatches}")
        for name in ("num_envs", "num_steps", "update_epochs", "num_minibatches", "total_timesteps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@struct.dataclass
class RunningStats:
    """Running mean and variance of observations (O,) (Welford, batched)."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def create(cls, size: int) -> RunningStats:
        return cls(jnp.zeros(size), jnp.ones(size), jnp.asarray(1e-4, jnp.float32))

    def update(self, x: jax.Array) -> RunningStats:
        """Fold a batch x (B, O) in."""
        n = x.shape[0]
        b_mean, b_var = x.mean(0), x.var(0)
        delta, tot = b_mean - self.mean, self.count + n
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / tot
        return RunningStats(self.mean + delta * n / tot, m2 / tot, tot)

    def normalize(self, x: jax.Array) -> jax.Array:
        return jnp.clip((x - self.mean) / jnp.sqrt(self.var + 1e-8), -10.0, 10.0)


@struct.dataclass
class TrainState:
    params: dict  # {"actor", "critic"}
    opt_state: Any
    obs_stats: RunningStats
    env_state: Any  # batched (num_envs,) environment State
    key: jax.Array
    update: jax.Array  # iterations done
    ep_return: jax.Array  # (num_envs,) running return of the current episode
    last_return: jax.Array  # (num_envs,) return of the last finished episode (nan before the first)


def gae(rewards, values, dones, last_value, gamma, lam):
    """Generalised advantage estimates and value targets over a (T, N) rollout."""

    def step(carry, x):
        adv, next_v = carry
        r, v, d = x
        delta = r + gamma * next_v * (1.0 - d) - v
        adv = delta + gamma * lam * (1.0 - d) * adv
        return (adv, v), adv

    _, adv = jax.lax.scan(step, (jnp.zeros_like(last_value), last_value), (rewards, values, dones), reverse=True)
    return adv, adv + values


def compute_ppo_loss(params, batch, *, actor, critic, policy, clip_eps, vf_coef, ent_coef, clip_value=True):
    """Clipped-surrogate PPO loss on a minibatch. batch: obs (B, O), action (B, A) or (B,), logp/value/adv/target (B,).

    Returns (loss, metrics) with metrics policy_loss, value_loss, entropy, approx_kl, clip_frac.
    """
    dist = actor.apply(params["actor"], batch["obs"])
    logp = policy.log_prob(dist, batch["action"])
    log_ratio = logp - batch["logp"]
    ratio = jnp.exp(log_ratio)
    adv = (batch["adv"] - batch["adv"].mean()) / (batch["adv"].std() + 1e-8)
    pg = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv))
    v = critic.apply(params["critic"], batch["obs"])
    v_err = (v - batch["target"]) ** 2
    if clip_value:
        v_clip = batch["value"] + jnp.clip(v - batch["value"], -clip_eps, clip_eps)
        v_err = jnp.maximum(v_err, (v_clip - batch["target"]) ** 2)
    v_loss = 0.5 * jnp.mean(v_err)
    ent = jnp.mean(policy.entropy(dist))
    loss = pg + vf_coef * v_loss - ent_coef * ent
    metrics = {"policy_loss": pg, "value_loss": v_loss, "entropy": ent,
               "approx_kl": jnp.mean((ratio - 1) - log_ratio),
               "clip_frac": jnp.mean((jnp.abs(ratio - 1) > clip_eps).astype(jnp.float32))}
    return loss, metrics


def _where(c, a, b):
    return jax.tree.map(lambda x, y: jnp.where(jnp.reshape(c, c.shape + (1,) * (x.ndim - c.ndim)), x, y), a, b)


class PPO:
    """The pure pieces of one PPO training on `env`; see the module docstring."""

    def __init__(self, config: PPOConfig, env):
        config.validate()
        self.config, self.env = config, env
        self.discrete = bool(getattr(env, "discrete", False))
        self.actor, self.critic, self.policy = make_ppo_networks(
            env.action_size, self.discrete, config.actor_hidden, config.critic_hidden, config.activation,
            config.init_log_std)
        self._tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.scale_by_adam(eps=1e-5))
        self._init_jit = jax.jit(self.init)
        self._iterate_jit = jax.jit(self.iterate, static_argnums=1)

    @property
    def hparams(self) -> dict[str, jax.Array]:
        """The vmappable hyper-parameters at their configured values."""
        c = self.config
        return {k: jnp.asarray(getattr(c, k), jnp.float32)
                for k in ("lr", "clip_eps", "ent_coef", "vf_coef", "gamma", "gae_lambda")}

    def init(self, key: jax.Array) -> TrainState:
        c = self.config
        k_actor, k_critic, k_env, key = jax.random.split(key, 4)
        obs0 = jnp.zeros((self.env.observation_size,))
        params = {"actor": self.actor.init(k_actor, obs0), "critic": self.critic.init(k_critic, obs0)}
        env_state = jax.vmap(self.env.reset)(jax.random.split(k_env, c.num_envs))
        nan = jnp.full((c.num_envs,), jnp.nan, jnp.float32)
        return TrainState(params, self._tx.init(params), RunningStats.create(self.env.observation_size), env_state,
                          key, jnp.zeros((), jnp.int32), jnp.zeros(c.num_envs), nan)

    def _normalize(self, stats: RunningStats, obs):
        return stats.normalize(obs) if self.config.normalize_obs else obs

    def _decay(self, start, final, frac):
        return start if final is None else start + (final - start) * frac

    def schedule(self, ts: TrainState, hp: dict) -> tuple[jax.Array, jax.Array, jax.Array | None]:
        """(learning rate, clip ratio, KL threshold or None) at this iteration."""
        c = self.config
        frac = ts.update / c.num_updates
        lr = hp["lr"] * (1.0 - frac) if c.anneal_lr else hp["lr"]
        kl_max = None if c.target_kl is None else self._decay(c.target_kl, c.target_kl_final, frac)
        return lr, self._decay(hp["clip_eps"], c.clip_eps_final, frac), kl_max

    def rollout(self, ts: TrainState, hp: dict):
        """`num_steps` vectorised steps. Returns ((env_state, key, ep_return, last_return), traj) with traj
        (T, N, ...) of obs (normalised), raw_obs, raw_next_obs (before any reset), action, logp, value,
        reward (scaled, truncations bootstrapped), done, terminal (done and not a truncation)."""
        c, env, policy = self.config, self.env, self.policy
        norm = lambda o: self._normalize(ts.obs_stats, o)
        v_fn = lambda o: self.critic.apply(ts.params["critic"], o)

        def env_step(carry, _):
            env_state, key, ep_ret, last_ret = carry
            key, k_act, k_reset = jax.random.split(key, 3)
            obs = norm(env_state.obs)
            dist = self.actor.apply(ts.params["actor"], obs)
            action = policy.sample(dist, k_act)
            logp, value = policy.log_prob(dist, action), v_fn(obs)
            nxt = jax.vmap(env.step)(env_state, action if self.discrete else jnp.clip(action, -1.0, 1.0))
            trunc = nxt.info["truncation"]
            reward = c.reward_scale * nxt.reward + hp["gamma"] * trunc * v_fn(norm(nxt.obs))
            done = nxt.done
            fresh = jax.vmap(env.reset)(jax.random.split(k_reset, c.num_envs))
            ep_ret = ep_ret + nxt.reward
            last_ret = jnp.where(done > 0, ep_ret, last_ret)
            ep_ret = jnp.where(done > 0, 0.0, ep_ret)
            tr = {"obs": obs, "raw_obs": env_state.obs, "raw_next_obs": nxt.obs, "action": action, "logp": logp,
                  "value": value, "reward": reward, "raw_reward": c.reward_scale * nxt.reward, "done": done,
                  "terminal": done * (1.0 - trunc)}
            return (_where(done > 0, fresh, nxt), key, ep_ret, last_ret), tr

        return jax.lax.scan(env_step, (ts.env_state, ts.key, ts.ep_return, ts.last_return), None,
                            length=c.num_steps)

    def ppo_epochs(self, params, opt_state, batch: dict, key, hp: dict, lr, clip_eps, kl_max, epochs: int):
        """`epochs` passes of `num_minibatches` clipped-surrogate steps over batch (B, ...), stopping once an
        epoch's mean KL exceeds kl_max. Returns (params, opt_state, metrics averaged, epochs_run summed)."""
        c, policy = self.config, self.policy
        size = jax.tree.leaves(batch)[0].shape[0]
        loss_fn = jax.value_and_grad(compute_ppo_loss, has_aux=True)

        def epoch(carry, k):
            params, opt_state, stopped = carry
            perm = jax.random.permutation(k, size)
            mbs = jax.tree.map(lambda x: x[perm].reshape((c.num_minibatches, -1) + x.shape[1:]), batch)

            def minibatch(carry, mb):
                params, opt_state = carry
                (_, m), g = loss_fn(params, mb, actor=self.actor, critic=self.critic, policy=policy,
                                    clip_eps=clip_eps, vf_coef=hp["vf_coef"], ent_coef=hp["ent_coef"],
                                    clip_value=c.clip_value)
                u, new_opt = self._tx.update(g, opt_state, params)
                new_params = optax.apply_updates(params, jax.tree.map(lambda x: -lr * x, u))
                return (_where(stopped, params, new_params), _where(stopped, opt_state, new_opt)), m

            (params, opt_state), m = jax.lax.scan(minibatch, (params, opt_state), mbs)
            m = jax.tree.map(jnp.mean, m)
            m["epochs_run"] = 1.0 - stopped.astype(jnp.float32)
            if kl_max is not None:
                stopped = stopped | (m["approx_kl"] > kl_max)
            return (params, opt_state, stopped), m

        (params, opt_state, _), m = jax.lax.scan(epoch, (params, opt_state, jnp.zeros((), bool)),
                                                 jax.random.split(key, epochs))
        return params, opt_state, {k: (v.sum() if k == "epochs_run" else v.mean()) for k, v in m.items()}

    def episode_metrics(self, ts: TrainState, last_ret) -> dict:
        seen = ~jnp.isnan(last_ret)
        ret = jnp.where(seen.any(), jnp.nansum(last_ret) / jnp.maximum(seen.sum(), 1), jnp.nan)
        return {"episode_return": ret, "env_steps": (ts.update + 1) * self.config.batch_size}

    def update(self, ts: TrainState, hp: dict | None = None) -> tuple[TrainState, dict]:
        """One iteration: rollout, GAE, minibatch epochs. Returns (ts, metrics of scalars)."""
        c = self.config
        hp = self.hparams if hp is None else hp
        lr, clip_eps, kl_max = self.schedule(ts, hp)
        (env_state, key, ep_ret, last_ret), traj = self.rollout(ts, hp)
        last_v = self.critic.apply(ts.params["critic"], self._normalize(ts.obs_stats, env_state.obs))
        adv, target = gae(traj["reward"], traj["value"], traj["done"], last_v, hp["gamma"], hp["gae_lambda"])
        batch = {k: traj[k].reshape((c.batch_size,) + traj[k].shape[2:]) for k in ("obs", "action", "logp", "value")}
        batch["adv"], batch["target"] = adv.reshape(-1), target.reshape(-1)
        key, k_epochs = jax.random.split(key)
        params, opt_state, metrics = self.ppo_epochs(ts.params, ts.opt_state, batch, k_epochs, hp, lr, clip_eps,
                                                     kl_max, c.update_epochs)
        metrics |= self.episode_metrics(ts, last_ret)
        stats = ts.obs_stats.update(traj["raw_obs"].reshape((c.batch_size, -1))) if c.normalize_obs else ts.obs_stats
        return TrainState(params, opt_state, stats, env_state, key, ts.update + 1, ep_ret, last_ret), metrics

    def iterate(self, ts: TrainState, n: int, hp: dict | None = None) -> tuple[TrainState, dict]:
        """`n` iterations as one scan; metrics stacked (n,)."""
        return jax.lax.scan(lambda s, _: self.update(s, hp), ts, None, length=n)

    def train(self, key: jax.Array, hp: dict | None = None) -> tuple[TrainState, dict]:
        """The whole training: (final TrainState, metrics stacked over `num_updates`)."""
        return self.iterate(self.init(key), self.config.num_updates, hp)

    def run(self, key: jax.Array, **kwargs) -> tuple[TrainState, list[dict]]:
        """The host loop `run_loop` on this learner."""
        return run_loop(self, key, **kwargs)

    num_updates = property(lambda self: self.config.num_updates)
    updates_done = staticmethod(lambda ts: int(ts.update))


def run_loop(learner, key: jax.Array, *, chunk: int = 10, progress_fn: Callable[[int, dict], None] | None = None,
             checkpointer=None, description: dict | None = None, mesh=None):
    """Host loop of a PPO-family learner: jitted chunks of `chunk` iterations, `progress_fn(env_steps, metrics)`
    after each, a checkpoint every `checkpointer.every` iterations; resumes from the newest checkpoint found.
    `mesh` (a `learners.sharding.device_mesh`, PPO only) splits the environments over its devices.
    Returns (state, history of per-chunk metrics)."""
    import numpy as np

    description = description or {}
    ts, history = learner._init_jit(key), []
    if checkpointer is not None and checkpointer.latest() is not None:
        _, ts, history, saved = checkpointer.restore(ts)
        if saved != description:
            raise ValueError(f"checkpoint in {checkpointer.directory} was made by {saved}, not {description}; "
                             "use another directory or delete it")
    iterate = learner._iterate_jit
    if mesh is not None and mesh.devices.size > 1:
        from learners.sharding import ppo_over_devices

        ts, iterate = ppo_over_devices(learner, ts, mesh)
    total = learner.num_updates
    while learner.updates_done(ts) < total:
        ts, m = iterate(ts, min(chunk, total - learner.updates_done(ts)))
        rec = {k: float(np.asarray(v)[-1]) for k, v in m.items()}
        history.append(rec)
        done = learner.updates_done(ts)
        if checkpointer is not None and (checkpointer.due(done) or done == total):
            checkpointer.save(done, ts, history, description)
        if progress_fn is not None:
            progress_fn(int(rec["env_steps"]), rec)
    return ts, history


def make_train(config: PPOConfig, env) -> PPO:
    return PPO(config, env)


def make_inference_fn(ppo: PPO, deterministic: bool = True):
    """(params, obs_stats) -> fn(obs (..., O)[, key]) -> environment action; pure, jittable, exportable."""

    def make(params, obs_stats: RunningStats):
        def fn(obs, key=None):
            dist = ppo.actor.apply(params["actor"], ppo._normalize(obs_stats, obs))
            a = ppo.policy.mode(dist) if deterministic or key is None else ppo.policy.sample(dist, key)
            return a if ppo.discrete else jnp.clip(a, -1.0, 1.0)

        return fn

    return make
