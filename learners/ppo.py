"""PPO in the purejaxrl style: one pure, jittable `train(key, hp)` over a Brax-interface environment.

`make_train(config, env)` returns a `PPO` whose pieces are all pure:
  init(key) -> TrainState;  update(ts, hp) -> (ts, metrics) is one iteration (a `lax.scan` rollout of
  `num_envs` × `num_steps` transitions, GAE, `update_epochs` epochs of `num_minibatches` clipped-surrogate
  steps with KL early stopping, observation-statistics update);  train(key, hp) scans `update` over all
  iterations. `vmap` `train` over keys (seeds) and over `hp` (a dict of float hyper-parameters, see
  `PPO.hparams`) to run many trainings as one program. `run` is the host loop for one training: progress,
  orbax checkpoints and resume sit outside the compiled chunks, as in Brax's `ppo/train.py`.

Episodes end where the environment says (`state.done`); finished environments restart from fresh reset states,
drawn once per iteration (`reset_every_step=False`: one `reset` per environment per rollout, so a second ending
within one rollout reuses that state, as Brax's `AutoResetWrapper` always does) or at every step (the earlier
behaviour, a `reset` of every environment at every step).
Time-limit endings (`info["truncation"]`) are masked out of the loss as Brax's `compute_gae` does (`truncation=
"mask"`, the default: the truncated step's δ and advantage are 0 and the accumulation is cut) or bootstrapped with
V of the final observation (`"bootstrap"`, the earlier behaviour, kept by `LEGACY` and Q-PPO's Table V settings).

The defaults follow Brax's `ppo.train` / `ppo/losses.py` (0.14.2) in the algorithm's choices (docs/ppo_vs_brax.md
lists every difference and what was measured): a tanh-squashed normal with a state-dependent softplus std,
no value clipping, no gradient clipping, a constant learning rate, Adam's eps 1e-8, GAE over `unroll_length`
segments recomputed with the current critic in every minibatch, time-limit endings masked. `LEGACY` holds the
earlier (purejaxrl-style) behaviour, which the published S3/S4 results were produced with.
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
    clip_value: bool = False  # clip V's change to ±clip_eps around the rollout's V (Brax: off)
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float | None = None  # global-norm gradient clipping (Brax: None)
    lr: float = 2.5e-4
    anneal_lr: bool = False  # linear decay to 0 (Brax: constant)
    adam_eps: float = 1e-8  # Brax: optax.adam's default
    target_kl: float | None = None  # stop an iteration's epochs once the epoch's mean KL exceeds it
    target_kl_final: float | None = None  # linear decay of the KL threshold to this
    normalize_obs: bool = True
    obs_stats_first: bool = True  # fold the rollout's observations into the statistics before the epochs (Brax)
    obs_clip: float | None = None  # clip normalised observations to ±obs_clip (Brax: no clip)
    reward_scale: float = 1.0
    actor_hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    weight_init: str = "lecun_uniform"  # or "orthogonal" (purejaxrl, 0.01-scaled policy output)
    distribution: str = "tanh_normal"  # or "normal" (state-independent log-std, action clipped), "tanh_mean" (same,
    # mean = tanh of the output layer)
    init_log_std: float = 0.0  # "normal" and "tanh_mean" only
    unroll_length: int | None = None  # GAE segments of this many steps (must divide num_steps); None: num_steps
    recompute_gae: bool = True  # GAE with the current critic in every minibatch (Brax) instead of once per rollout
    reset_every_step: bool = False  # draw fresh reset states at every step instead of once per rollout
    truncation: str = "mask"  # time limits: "mask" the truncated step (Brax), or "bootstrap" with V(final obs)
    advantage: str = "gae"  # "gae": A = Σ(γλ)^l δ; "brax": A = r + γ v_λ(s') − V(s) (Brax's compute_gae)

    @property
    def segment(self) -> int:
        return self.unroll_length or self.num_steps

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
        if self.num_steps % self.segment:
            raise ValueError(f"unroll_length = {self.unroll_length} does not divide num_steps = {self.num_steps}")
        if (self.batch_size // self.segment) % self.num_minibatches:
            raise ValueError(f"the {self.batch_size // self.segment} segments of {self.segment} steps do not divide "
                             f"into num_minibatches = {self.num_minibatches}")
        for name, allowed in (("truncation", ("bootstrap", "mask")), ("advantage", ("gae", "brax"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")


# The earlier behaviour (purejaxrl-style), kept for the published S3/S4 results: `legacy_config(...)`.
LEGACY: dict = dict(clip_value=True, max_grad_norm=0.5, anneal_lr=True, adam_eps=1e-5, obs_stats_first=False,
                    obs_clip=10.0, weight_init="orthogonal", distribution="normal", recompute_gae=False,
                    reset_every_step=True, truncation="bootstrap")

# Brax 0.14.2 `ppo.train`'s own choices beyond the shared hyper-parameters: what `train` does by default.
BRAX: dict = dict(clip_eps=0.3, truncation="mask", advantage="brax", actor_hidden=(32,) * 4,
                  critic_hidden=(256,) * 5, activation="swish")


def legacy_config(**overrides) -> PPOConfig:
    """A config with the earlier behaviour (`LEGACY`) and `overrides`."""
    return PPOConfig(**{**LEGACY, **overrides})


def brax_config(**overrides) -> PPOConfig:
    """A config that does what Brax's `ppo.train` does by default (`BRAX`), with `overrides`."""
    return PPOConfig(**{**BRAX, **overrides})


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

    def normalize(self, x: jax.Array, clip: float | None = 10.0) -> jax.Array:
        z = (x - self.mean) / jnp.sqrt(self.var + 1e-8)
        return z if clip is None else jnp.clip(z, -clip, clip)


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
    """Generalised advantage estimates and value targets over a (T, N) rollout: `dones` cut both the bootstrap
    and the accumulation (time-limit rewards must already carry γ V(final obs))."""

    def step(carry, x):
        adv, next_v = carry
        r, v, d = x
        delta = r + gamma * next_v * (1.0 - d) - v
        adv = delta + gamma * lam * (1.0 - d) * adv
        return (adv, v), adv

    _, adv = jax.lax.scan(step, (jnp.zeros_like(last_value), last_value), (rewards, values, dones), reverse=True)
    return adv, adv + values


def segment_gae(truncation, termination, rewards, values, bootstrap_value, gamma, lam, *, advantage="gae"):
    """(value targets v_λ, advantages) over (T, B) segments, as Brax's `ppo.losses.compute_gae`: a termination cuts
    the bootstrap and the accumulation, a truncation zeroes its step's δ and advantage and cuts the accumulation
    (the step is masked; bootstrapping instead means adding γ V(final obs) to its reward and passing it as a
    termination). advantage "gae": A_t = v_λ,t − V_t; "brax": A_t = r_t + γ(1 − term_t) v_λ,t+1 − V_t."""
    mask = 1.0 - truncation
    v_next = jnp.concatenate([values[1:], bootstrap_value[None]], 0)
    deltas = (rewards + gamma * (1.0 - termination) * v_next - values) * mask

    def step(acc, x):
        m, d, term = x
        acc = d + gamma * (1.0 - term) * m * lam * acc
        return acc, acc

    _, vs_minus_v = jax.lax.scan(step, jnp.zeros_like(bootstrap_value), (mask, deltas, termination), reverse=True)
    vs = vs_minus_v + values
    if advantage == "brax":
        vs_next = jnp.concatenate([vs[1:], bootstrap_value[None]], 0)
        adv = (rewards + gamma * (1.0 - termination) * vs_next - values) * mask
    else:
        adv = vs_minus_v
    return jax.lax.stop_gradient(vs), jax.lax.stop_gradient(adv)


def compute_ppo_loss(params, batch, key=None, *, actor, critic, policy, clip_eps, vf_coef, ent_coef,
                     clip_value=False, gae_kw=None, normalize=None):
    """Clipped-surrogate PPO loss on a minibatch.

    batch, with advantages given: obs (B, O), action (B, A) or (B,), logp/value/adv/target (B,).
    batch, without "adv" (`gae_kw`: a dict of gamma, lam, advantage): segments obs (B, L, O), next_obs (B, O) (after the
    segment's last step), action, logp, value, reward, termination, truncation (B, L); the targets and advantages
    are recomputed with the current critic (Brax's loss). `normalize(obs)` applies observation statistics
    (identity if None). `key` draws the tanh-normal entropy sample.

    Returns (loss, metrics) with metrics policy_loss, value_loss, entropy, approx_kl, clip_frac.
    """
    norm = (lambda o: o) if normalize is None else normalize
    obs = norm(batch["obs"])
    dist = actor.apply(params["actor"], obs)
    v = critic.apply(params["critic"], obs)
    if "adv" in batch:
        adv_raw, target = batch["adv"], batch["target"]
    else:
        swap = lambda x: jnp.swapaxes(x, 0, 1)  # (B, L) -> (L, B)
        boot = critic.apply(params["critic"], norm(batch["next_obs"]))
        target, adv_raw = segment_gae(swap(batch["truncation"]), swap(batch["termination"]), swap(batch["reward"]),
                                      swap(v), boot, gae_kw["gamma"], gae_kw["lam"], advantage=gae_kw["advantage"])
        target, adv_raw = swap(target), swap(adv_raw)
    logp = policy.log_prob(dist, batch["action"])
    log_ratio = logp - batch["logp"]
    ratio = jnp.exp(log_ratio)
    adv = (adv_raw - adv_raw.mean()) / (adv_raw.std() + 1e-8)
    pg = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv))
    v_err = (v - target) ** 2
    if clip_value:
        v_clip = batch["value"] + jnp.clip(v - batch["value"], -clip_eps, clip_eps)
        v_err = jnp.maximum(v_err, (v_clip - target) ** 2)
    v_loss = 0.5 * jnp.mean(v_err)
    ent = jnp.mean(policy.entropy(dist, key))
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
            config.init_log_std, config.distribution, config.weight_init)
        adam = optax.scale_by_adam(eps=config.adam_eps)
        self._tx = adam if config.max_grad_norm is None else optax.chain(
            optax.clip_by_global_norm(config.max_grad_norm), adam)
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
        return stats.normalize(obs, self.config.obs_clip) if self.config.normalize_obs else obs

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
        (T, N, ...) of obs (normalised), raw_obs, raw_next_obs (before any reset), action (the policy's: pre-tanh
        for "tanh_normal"), logp, value, reward (scaled; with truncation "bootstrap", truncations bootstrapped),
        raw_reward (scaled), done, terminal (done and not a truncation), truncation."""
        c, env, policy = self.config, self.env, self.policy
        norm = lambda o: self._normalize(ts.obs_stats, o)
        v_fn = lambda o: self.critic.apply(ts.params["critic"], o)

        pool = None if c.reset_every_step else jax.vmap(env.reset)(
            jax.random.split(jax.random.fold_in(ts.key, 7), c.num_envs))

        def env_step(carry, _):
            env_state, key, ep_ret, last_ret = carry
            key, k_act, k_reset = jax.random.split(key, 3)
            obs = norm(env_state.obs)
            dist = self.actor.apply(ts.params["actor"], obs)
            action = policy.sample(dist, k_act)
            logp, value = policy.log_prob(dist, action), v_fn(obs)
            nxt = jax.vmap(env.step)(env_state, policy.postprocess(action))
            trunc = nxt.info["truncation"]
            reward = c.reward_scale * nxt.reward
            if c.truncation == "bootstrap":
                reward = reward + hp["gamma"] * trunc * v_fn(norm(nxt.obs))
            done = nxt.done
            fresh = jax.vmap(env.reset)(jax.random.split(k_reset, c.num_envs)) if c.reset_every_step else pool
            ep_ret = ep_ret + nxt.reward
            last_ret = jnp.where(done > 0, ep_ret, last_ret)
            ep_ret = jnp.where(done > 0, 0.0, ep_ret)
            tr = {"obs": obs, "raw_obs": env_state.obs, "raw_next_obs": nxt.obs, "action": action, "logp": logp,
                  "value": value, "reward": reward, "raw_reward": c.reward_scale * nxt.reward, "done": done,
                  "terminal": done * (1.0 - trunc), "truncation": trunc}
            return (_where(done > 0, fresh, nxt), key, ep_ret, last_ret), tr

        return jax.lax.scan(env_step, (ts.env_state, ts.key, ts.ep_return, ts.last_return), None,
                            length=c.num_steps)

    def ppo_epochs(self, params, opt_state, batch: dict, key, hp: dict, lr, clip_eps, kl_max, epochs: int,
                   stats: RunningStats | None = None):
        """`epochs` passes of `num_minibatches` clipped-surrogate steps over batch (B, ...) (reshuffled each
        epoch), stopping once an epoch's mean KL exceeds kl_max. With `recompute_gae` the batch holds segments
        (see `compute_ppo_loss`) and obs are normalised with `stats` in the loss. Returns (params, opt_state,
        metrics averaged, epochs_run summed)."""
        c, policy = self.config, self.policy
        size = jax.tree.leaves(batch)[0].shape[0]
        loss_fn = jax.value_and_grad(compute_ppo_loss, has_aux=True)
        gae_kw = None if "adv" in batch else {"gamma": hp["gamma"], "lam": hp["gae_lambda"],
                                              "advantage": c.advantage}
        normalize = None if stats is None else (lambda o: self._normalize(stats, o))

        def epoch(carry, k):
            params, opt_state, stopped = carry
            k_perm, k_ent = k, jax.random.fold_in(k, 1)
            perm = jax.random.permutation(k_perm, size)
            mbs = jax.tree.map(lambda x: x[perm].reshape((c.num_minibatches, -1) + x.shape[1:]), batch)

            def minibatch(carry, xs):
                params, opt_state = carry
                mb, k_mb = xs
                (_, m), g = loss_fn(params, mb, k_mb, actor=self.actor, critic=self.critic, policy=policy,
                                    clip_eps=clip_eps, vf_coef=hp["vf_coef"], ent_coef=hp["ent_coef"],
                                    clip_value=c.clip_value, gae_kw=gae_kw, normalize=normalize)
                u, new_opt = self._tx.update(g, opt_state, params)
                new_params = optax.apply_updates(params, jax.tree.map(lambda x: -lr * x, u))
                return (_where(stopped, params, new_params), _where(stopped, opt_state, new_opt)), m

            (params, opt_state), m = jax.lax.scan(minibatch, (params, opt_state),
                                                  (mbs, jax.random.split(k_ent, c.num_minibatches)))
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

    def segments(self, traj: dict) -> dict:
        """The rollout (T, N, ...) as (T / L · N, L, ...) segments of `unroll_length` L steps, each with the raw
        observation after its last step (`next_obs`, (S, O)); truncations are terminations under "bootstrap"."""
        c = self.config
        T, N, L = c.num_steps, c.num_envs, c.segment

        def seg(x):
            x = x.reshape((T // L, L, N) + x.shape[2:])
            return jnp.swapaxes(x, 1, 2).reshape((T // L * N, L) + x.shape[3:])

        boot = c.truncation == "bootstrap"
        out = {"obs": seg(traj["raw_obs"]), "action": seg(traj["action"]), "logp": seg(traj["logp"]),
               "value": seg(traj["value"]), "reward": seg(traj["reward"]),
               "termination": seg(traj["done"] if boot else traj["terminal"]),
               "truncation": seg(jnp.zeros_like(traj["done"]) if boot else traj["truncation"])}
        out["next_obs"] = seg(traj["raw_next_obs"])[:, -1]
        return out

    def update(self, ts: TrainState, hp: dict | None = None) -> tuple[TrainState, dict]:
        """One iteration: rollout, (observation statistics,) GAE, minibatch epochs. Returns (ts, scalar metrics)."""
        c = self.config
        hp = self.hparams if hp is None else hp
        lr, clip_eps, kl_max = self.schedule(ts, hp)
        (env_state, key, ep_ret, last_ret), traj = self.rollout(ts, hp)
        new_stats = ts.obs_stats.update(traj["raw_obs"].reshape((c.batch_size, -1))) if c.normalize_obs \
            else ts.obs_stats
        loss_stats = new_stats if c.obs_stats_first else ts.obs_stats
        seg = self.segments(traj)
        if c.recompute_gae:
            batch = seg
        else:
            v = self.critic.apply(ts.params["critic"], self._normalize(ts.obs_stats, seg["obs"]))
            boot = self.critic.apply(ts.params["critic"], self._normalize(ts.obs_stats, seg["next_obs"]))
            sw = lambda x: jnp.swapaxes(x, 0, 1)
            target, adv = segment_gae(sw(seg["truncation"]), sw(seg["termination"]), sw(seg["reward"]), sw(v), boot,
                                      hp["gamma"], hp["gae_lambda"], advantage=c.advantage)
            # back to the rollout's (T, N) order, flattened time-major as the single transitions are shuffled
            T, N, L = c.num_steps, c.num_envs, c.segment
            unseg = lambda x: jnp.swapaxes(sw(x).reshape((T // L, N, L)), 1, 2).reshape(-1)
            batch = {k: traj[k].reshape((c.batch_size,) + traj[k].shape[2:]) for k in ("raw_obs", "action", "logp",
                                                                                      "value")}
            batch["obs"] = batch.pop("raw_obs")
            batch["adv"], batch["target"] = unseg(adv), unseg(target)
        key, k_epochs = jax.random.split(key)
        params, opt_state, metrics = self.ppo_epochs(ts.params, ts.opt_state, batch, k_epochs, hp, lr, clip_eps,
                                                     kl_max, c.update_epochs, stats=loss_stats)
        metrics |= self.episode_metrics(ts, last_ret)
        return TrainState(params, opt_state, new_stats, env_state, key, ts.update + 1, ep_ret, last_ret), metrics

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
            return ppo.policy.postprocess(a)

        return fn

    return make
