"""Q-PPO (the thesis, §3.2.2–3.2.3, Algorithm 1, Table V): PPO whose advantage comes from a learned Q-critic,
plus imagined rollouts of a learned dynamics model.

`QPPOConfig()` is the thesis's method (`variant="thesis"`); one iteration k of `QPPO.update` follows Algorithm 1:
 5. collect `num_envs` trajectories of `num_steps` with π_θk (`learners.ppo.PPO.rollout`);
 6. from `n_imagined` states drawn at random from each trajectory, imagine partial trajectories of
    `imagine_steps` steps with the current model T_ωk and actions from π_θk;
 7. add all real and imagined (s, a, r, s', terminal) to the replay buffer D (full: random entries are replaced);
 8. Â'_t = Σ_l (γλ)^l (Q_φk(s_{t+l}, a_{t+l}) − V_ηk(s_{t+l})) (eq. 3.2.5), cut at episode ends;
 9. `ppo.update_epochs` epochs of the clipped surrogate (3.2.2) on the policy alone, stopped once the mean
    KL[π_θk ‖ π_θ] over the batch exceeds the threshold (`compute_policy_loss`, `QPPO.policy_epochs`);
10. `value_epochs` epochs of the TD(0) value loss of Algorithm 1, step 10 (`compute_value_loss`);
11–14. sample a training set R_k from D; `q_epochs` epochs of the Q loss (3.2.8) towards
    r + γ(1 − d) Q_targ(s', ã'), ã' from the updated policy, with a Polyak step (3.2.10) after every Q update;
    `model_epochs` epochs of the model's MSE (3.2.11) on the same R_k.
Policy (continuous actions): Dense(256)×3 then tanh, the mean of a Gaussian with identity covariance (no learned
std; `TanhMeanActor`); discrete actions (CartPole, MountainCar, for which the thesis names no head) keep a
categorical head. Policy, value, Q and model each have their own Adam. `schedule` gives the per-iteration values.

How Table V and §3.2.3 were read (the converted text garbles some cells) — docs/s4_laparoscope.md lists them all:
- "decrease linearly with iterations" (policy lr, clip ratio) and the KL threshold "first set at 100 and then
  decreased linearly throughout training": all three fall linearly to 0 at the end of training, x·(1 − k/K),
  as in the PPO reference code's linear schedule (OpenAI baselines); the end value is not stated.
- "Value function training epochs per iteration | 30 | 35", "Dynamic model ... | 15 | -5" and "Maximum
  interactions per imaginary trajectory | 8 | J": the second number of each row is the wrapped row label's
  line read as a cell by the converter; the values are 30, 15 and 8 (the issue and the row order agree).
- "Number imaginary partial trajectory 20" is per trajectory: §3.2.2 draws the seed states "for each
  trajectory", so an iteration imagines `n_imagined` × `num_envs` partial trajectories.
- The KL is KL[π_old ‖ π_new] (eq. 3.2.1's constraint), exact for the Gaussian (½‖Δμ‖² with identity covariance)
  and the categorical head, averaged over the iteration's batch after every policy epoch.
- The value loss's target r + γV_η(s') uses the current η but is held fixed in the gradient (semi-gradient TD(0),
  as Q's target 3.2.9 is a regression target); it carries (1 − terminal), as (3.2.9) does — the laparoscope
  has no terminal states, so the thesis's formula needed none.
- "Epoch" for Q and the model is one pass over R_k in minibatches of `batch`; R_k's size (`train_set`) and all
  minibatch sizes are not given (ours: R_k as large as the iteration's new transitions).
Not in the thesis (ours): hidden activations (tanh for policy/value, ReLU for Q/model), Adam, the buffer size,
minibatch sizes, observation and advantage normalisation, the model's reward head (imagined transitions need a
reward; the thesis's laparoscope reward is a function of the state), clipping sampled actions to [-1, 1].

`legacy_config()` (`variant="legacy"`) is the earlier variant, with which the published Q-PPO results were made:
model trained before imagining from buffer states, Q updated before the advantage, 30 Q and 15 model minibatch
steps, policy lr 3e-4 (decaying to 0), Q lr 1e-3, one joint actor-critic Adam, PPO's policy head (learned
log-std, linear output, clipped action) and V trained towards Â' + V.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from learners.networks.policies import MLP, Policy
from learners.ppo import PPO, PPOConfig, TrainState, run_loop
from learners.ppo import legacy_config as ppo_legacy_config

# Table V's PPO-side settings (the PPOConfig fields the thesis variant reads are listed in `QPPOConfig`)
THESIS_PPO: dict = dict(
    num_envs=5, num_steps=1400, total_timesteps=1000 * 5 * 1400,  # 5 trajectories × 1400, 1000 iterations
    update_epochs=30, num_minibatches=5,  # policy epochs (Table V); minibatches: ours (one per trajectory's worth)
    gamma=0.99, gae_lambda=0.95,
    lr=1e-3, anneal_lr=True,  # 0.001 then decreasing linearly (to 0); the value function's is the same
    clip_eps=0.1, clip_eps_final=0.0,  # 0.1 then decreasing linearly (to 0)
    target_kl=100.0, target_kl_final=0.0,  # KL early stop: from 100, decreasing linearly (to 0)
    ent_coef=0.0, actor_hidden=(256, 256, 256), critic_hidden=(256, 256, 256), activation="tanh",
    weight_init="orthogonal", distribution="normal", max_grad_norm=None, obs_stats_first=False, obs_clip=10.0,
    truncation="bootstrap")  # time limits bootstrapped, as when the published results were made

# the PPO settings of the earlier variant (`legacy_config`)
LEGACY_PPO: dict = dict(
    num_envs=5, num_steps=1400, total_timesteps=1000 * 5 * 1400, update_epochs=30, num_minibatches=4,
    gamma=0.99, gae_lambda=0.95, clip_eps=0.1, clip_eps_final=0.02, target_kl=100.0, target_kl_final=0.02,
    lr=3e-4, ent_coef=0.0, clip_value=False, actor_hidden=(256, 256, 256), critic_hidden=(256, 256, 256),
    unroll_length=350)  # unused by Q-PPO; lets PPOConfig.validate accept 5 environments in 4 minibatches


def thesis_ppo(**overrides) -> PPOConfig:
    """Table V's PPO settings (`THESIS_PPO`) with `overrides` (e.g. num_envs, num_steps, total_timesteps)."""
    return PPOConfig(**{**THESIS_PPO, **overrides})


@dataclasses.dataclass(frozen=True)
class QPPOConfig:
    """Q-PPO settings; the defaults are Table V's (see the module docstring).

    The thesis variant reads from `ppo`: num_envs, num_steps, total_timesteps, update_epochs (policy epochs),
    num_minibatches (policy and value minibatches), gamma, gae_lambda, lr, anneal_lr, clip_eps(_final),
    target_kl(_final), adam_eps, normalize_obs, obs_clip, reward_scale, actor/critic_hidden, activation,
    weight_init, reset_every_step; the other PPO fields (entropy, value coefficient and clipping, gradient
    clipping, GAE options) do not apply to it."""

    variant: str = "thesis"  # or "legacy" (`legacy_config`)
    ppo: PPOConfig = dataclasses.field(default_factory=thesis_ppo)
    value_epochs: int = 30  # Table V
    q_epochs: int = 5  # Table V
    model_epochs: int = 15  # Table V
    q_lr: float = 0.01  # Table V
    model_lr: float = 0.001  # Table V
    polyak: float = 0.995  # Table V
    n_imagined: int = 20  # Table V: imagined partial trajectories (thesis: per trajectory; legacy: in all)
    imagine_steps: int = 8  # Table V: maximum interactions per imagined trajectory
    q_hidden: tuple[int, ...] = (128, 128, 128)  # Table V
    model_hidden: tuple[int, ...] = (128, 128, 128)  # Table V
    batch: int = 256  # Q / model minibatch size (ours)
    train_set: int | None = None  # size of R_k (thesis variant); None: the iteration's new transitions (ours)
    buffer_size: int = 100_000  # ours
    normalize_adv: bool = True  # standardise Â' per minibatch (ours; the thesis does not say)
    q_steps: int = 30  # legacy variant only: Q minibatch steps per iteration
    model_steps: int = 15  # legacy variant only: model minibatch steps per iteration

    def validate(self) -> None:
        if self.variant not in ("thesis", "legacy"):
            raise ValueError(f"variant must be 'thesis' or 'legacy', got {self.variant!r}")
        for name in ("value_epochs", "q_epochs", "model_epochs", "batch", "n_imagined", "imagine_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def legacy_config(**overrides) -> QPPOConfig:
    """The earlier Q-PPO variant (module docstring), with which the published Q-PPO results were produced."""
    base = dict(variant="legacy", ppo=ppo_legacy_config(**LEGACY_PPO), q_lr=1e-3, model_lr=1e-3, q_steps=30,
                model_steps=15)
    return QPPOConfig(**{**base, **overrides})


class TanhMeanActor(nn.Module):
    """Table V's policy: MLP `hidden` then tanh, the mean (..., A) of a Gaussian with identity covariance.
    Returns (mean, log_std) with log_std ≡ 0 (a constant, not a parameter)."""

    hidden: Sequence[int]
    action_size: int
    activation: str = "tanh"
    weight_init: str = "orthogonal"

    @nn.compact
    def __call__(self, obs):
        mean = jnp.tanh(MLP(self.hidden, self.action_size, self.activation, out_scale=0.01,
                            weight_init=self.weight_init)(obs))
        return mean, jnp.zeros_like(mean)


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
    """ρ·target + (1 − ρ)·online, leaf by leaf (eq. 3.2.10)."""
    return jax.tree.map(lambda t, o: rho * t + (1.0 - rho) * o, target, online)


def q_advantage(q, v, dones, gamma, lam):
    """Σ_l (γλ)^l (Q − V) over a (T, N) rollout, cut at episode ends (done) (eq. 3.2.5)."""

    def step(adv, x):
        d, qv = x
        adv = qv + gamma * lam * (1.0 - d) * adv
        return adv, adv

    return jax.lax.scan(step, jnp.zeros_like(q[0]), (dones, q - v), reverse=True)[1]


def policy_kl(discrete: bool, old, new):
    """KL[old ‖ new] (...,) of two actor outputs: logits, or Gaussian (mean, log_std) (½‖Δμ‖² at identity)."""
    if discrete:
        lp_old, lp_new = jax.nn.log_softmax(old), jax.nn.log_softmax(new)
        return jnp.sum(jnp.exp(lp_old) * (lp_old - lp_new), -1)
    (m0, ls0), (m1, ls1) = old, new
    return jnp.sum(ls1 - ls0 + (jnp.exp(2 * ls0) + (m0 - m1) ** 2) / (2 * jnp.exp(2 * ls1)) - 0.5, -1)


def compute_policy_loss(params, batch, key=None, *, actor, policy, clip_eps, normalize_adv=True):
    """−(3.2.2): the negated clipped surrogate on batch obs (B, O), action, logp (of the rollout policy), adv (B,).
    Returns (loss, metrics: policy_loss, clip_frac)."""
    dist = actor.apply(params, batch["obs"])
    ratio = jnp.exp(policy.log_prob(dist, batch["action"]) - batch["logp"])
    adv = batch["adv"]
    if normalize_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    loss = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv))
    return loss, {"policy_loss": loss,
                  "clip_frac": jnp.mean((jnp.abs(ratio - 1) > clip_eps).astype(jnp.float32))}


def compute_value_loss(params, batch, key=None, *, critic, gamma):
    """Algorithm 1, step 10: (1/N) Σ_i (V_η(s_i) − (r_i + γ(1 − d_i) V_η(s'_i)))², the target held fixed in the
    gradient. batch: obs, next_obs (B, O), reward, terminal (B,). Returns (loss, metrics: value_loss)."""
    v = critic.apply(params, batch["obs"])
    target = batch["reward"] + gamma * (1.0 - batch["terminal"]) * critic.apply(params, batch["next_obs"])
    loss = jnp.mean((v - jax.lax.stop_gradient(target)) ** 2)
    return loss, {"value_loss": loss}


def _minibatches(key, batch: dict, n: int) -> dict:
    """batch (B, ...) shuffled and cut into n minibatches (n, B // n, ...) (the remainder is left out)."""
    size = jax.tree.leaves(batch)[0].shape[0]
    perm = jax.random.permutation(key, size)[: size - size % n]
    return jax.tree.map(lambda x: x[perm].reshape((n, -1) + x.shape[1:]), batch)


def _where(c, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


@struct.dataclass
class QPPOState:
    base: TrainState  # thesis variant: opt_state is {"actor", "critic"} Adam states
    q_params: dict
    q_target: dict
    q_opt: optax.OptState
    model_params: dict
    model_opt: optax.OptState
    buffer: ReplayBuffer


class QPPO:
    """Q-PPO on `env`: `init`, `update`, `iterate`, `train`, `run` as in `learners.ppo.PPO`."""

    def __init__(self, config: QPPOConfig, env):
        config.validate()
        self.config, self.env = config, env
        self.ppo = PPO(config.ppo, env)
        self.discrete = self.ppo.discrete
        self.thesis = config.variant == "thesis"
        if self.thesis and not self.discrete:  # the rollout, evaluation and export use this actor
            pc = config.ppo
            self.ppo.actor = TanhMeanActor(tuple(pc.actor_hidden), env.action_size, pc.activation, pc.weight_init)
            self.ppo.policy = Policy(False, "normal")
        # discrete: Q(s, ·) over all actions from obs; continuous: Q(s, a) on [obs, action]
        self.q_net = MLP(config.q_hidden, env.action_size if self.discrete else 1, "relu")
        self.model = MLP(config.model_hidden, env.observation_size + 1, "relu")
        self._adam = optax.scale_by_adam(eps=config.ppo.adam_eps)  # thesis: policy and value, lr applied by hand
        self._q_tx, self._m_tx = optax.adam(config.q_lr), optax.adam(config.model_lr)
        self._init_jit = jax.jit(self.init)
        self._iterate_jit = jax.jit(self.iterate, static_argnums=1)

    @property
    def hparams(self) -> dict:
        return self.ppo.hparams

    def init(self, key: jax.Array) -> QPPOState:
        k_base, k_q, k_m = jax.random.split(key, 3)
        base = self.ppo.init(k_base)
        if self.thesis:
            base = base.replace(opt_state={k: self._adam.init(base.params[k]) for k in ("actor", "critic")})
        o, a = self.env.observation_size, self.env.action_size
        sa = jnp.zeros(o + a)
        q = self.q_net.init(k_q, jnp.zeros(o) if self.discrete else sa)
        m = self.model.init(k_m, sa)
        action = jnp.zeros((), jnp.int32) if self.discrete else jnp.zeros(a)
        ex = {"obs": jnp.zeros(o), "action": action, "reward": jnp.zeros(()), "next_obs": jnp.zeros(o),
              "terminal": jnp.zeros(())}
        return QPPOState(base, q, q, self._q_tx.init(q), m, self._m_tx.init(m),
                         ReplayBuffer.create(self.config.buffer_size, ex))

    def schedule(self, update, hp: dict | None = None) -> dict:
        """Learning rates, clip ratio and KL threshold (or None) at iteration `update` (0-based)."""
        c, hp = self.config.ppo, self.hparams if hp is None else hp
        left = 1.0 - jnp.asarray(update, jnp.float32) / c.num_updates  # 1 at the first iteration, 1/K at the last
        decay = lambda x, final: x if final is None else final + (x - final) * left
        lr = hp["lr"] * left if c.anneal_lr else hp["lr"]
        kl_max = None if c.target_kl is None else decay(c.target_kl, c.target_kl_final)
        return {"policy_lr": lr, "value_lr": lr, "q_lr": self.config.q_lr, "model_lr": self.config.model_lr,
                "clip_eps": decay(hp["clip_eps"], c.clip_eps_final), "kl_max": kl_max}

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

    def imagine_from(self, params, model_params, start, key):
        """Partial trajectories of `imagine_steps` from start (n, O) (normalised obs) through the model with
        actions of the policy `params`. Returns traj (T_i, n, ...): obs, action, logp, reward, next_obs,
        terminal (all 0: the model predicts no terminations)."""
        n = start.shape[0]

        def step(obs, k):
            a, logp = self._act(params, obs, k)
            nxt, r = self.predict(model_params, obs, self._env_action(a))
            return nxt, {"obs": obs, "action": a, "logp": logp, "reward": r, "next_obs": nxt,
                         "terminal": jnp.zeros(n)}

        return jax.lax.scan(step, start, jax.random.split(key, self.config.imagine_steps))[1]

    def imagine(self, qs: QPPOState, key: jax.Array, stats):
        """`n_imagined` trajectories from buffer states (the legacy variant's seeds); see `imagine_from`."""
        k0, key = jax.random.split(key)
        start = stats.normalize(qs.buffer.sample(k0, self.config.n_imagined)["obs"])
        return self.imagine_from(qs.base.params, qs.model_params, start, key)

    def seed_states(self, obs, key):
        """`n_imagined` states drawn at random from each trajectory of obs (T, N, O): (n_imagined · N, O)."""
        T, N = obs.shape[:2]
        t = jax.random.randint(key, (self.config.n_imagined, N), 0, T)
        return obs[t, jnp.arange(N)[None, :]].reshape((-1,) + obs.shape[2:])

    def policy_epochs(self, params, opt_state, batch: dict, key, lr, clip_eps, kl_max, epochs: int):
        """Algorithm 1, step 9: `epochs` passes of `num_minibatches` clipped-surrogate Adam steps on the actor
        params over batch obs, action, logp, adv (B, ...); after each epoch the mean KL[π_old ‖ π] over the batch
        (π_old: the actor at entry) is measured and, once it exceeds kl_max, the remaining epochs are skipped.
        Returns (params, opt_state, metrics: policy_loss, clip_frac, kl (epochs,), epochs_run)."""
        actor, policy, nmb = self.ppo.actor, self.ppo.policy, self.config.ppo.num_minibatches
        old = actor.apply(params, batch["obs"])
        grad = jax.grad(compute_policy_loss, has_aux=True)

        def run_epoch(p, s, k):
            def mb_step(carry, mb):
                p, s = carry
                g, m = grad(p, mb, actor=actor, policy=policy, clip_eps=clip_eps,
                            normalize_adv=self.config.normalize_adv)
                u, s = self._adam.update(g, s, p)
                return (optax.apply_updates(p, jax.tree.map(lambda x: -lr * x, u)), s), m

            (p, s), m = jax.lax.scan(mb_step, (p, s), _minibatches(k, batch, nmb))
            kl = jnp.mean(policy_kl(self.discrete, old, actor.apply(p, batch["obs"])))
            return p, s, {**jax.tree.map(jnp.mean, m), "kl": kl}

        def epoch(carry, k):
            p, s, stopped = carry
            skip = lambda p, s, k: (p, s, {"policy_loss": jnp.nan, "clip_frac": jnp.nan, "kl": jnp.nan})
            p, s, m = jax.lax.cond(stopped, skip, run_epoch, p, s, k)
            m["ran"] = 1.0 - stopped.astype(jnp.float32)
            if kl_max is not None:
                stopped = stopped | (m["kl"] > kl_max)
            return (p, s, stopped), m

        (params, opt_state, _), m = jax.lax.scan(epoch, (params, opt_state, jnp.zeros((), bool)),
                                                 jax.random.split(key, epochs))
        metrics = {"policy_loss": jnp.nanmean(m["policy_loss"]), "clip_frac": jnp.nanmean(m["clip_frac"]),
                   "kl": m["kl"], "epochs_run": m["ran"].sum()}
        return params, opt_state, metrics

    def value_epochs(self, params, opt_state, batch: dict, key, lr, gamma, epochs: int):
        """Algorithm 1, step 10: `epochs` passes of `num_minibatches` Adam steps of `compute_value_loss` on the
        critic params over batch obs, next_obs, reward, terminal. Returns (params, opt_state, mean loss)."""
        grad = jax.value_and_grad(compute_value_loss, has_aux=True)

        def mb_step(carry, mb):
            p, s = carry
            (val, _), g = grad(p, mb, critic=self.ppo.critic, gamma=gamma)
            u, s = self._adam.update(g, s, p)
            return (optax.apply_updates(p, jax.tree.map(lambda x: -lr * x, u)), s), val

        def epoch(carry, k):
            return jax.lax.scan(mb_step, carry, _minibatches(k, batch, self.config.ppo.num_minibatches))

        (params, opt_state), loss = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, epochs))
        return params, opt_state, loss.mean()

    def update(self, qs: QPPOState, hp: dict | None = None) -> tuple[QPPOState, dict]:
        """One iteration (Algorithm 1, or the legacy variant's). Returns (state, scalar metrics)."""
        return self._update_thesis(qs, hp) if self.thesis else self._update_legacy(qs, hp)

    def _update_thesis(self, qs: QPPOState, hp: dict | None = None) -> tuple[QPPOState, dict]:
        c, ppo, pc = self.config, self.ppo, self.config.ppo
        hp = self.hparams if hp is None else hp
        ts = qs.base
        sch = self.schedule(ts.update, hp)
        (env_state, key, ep_ret, last_ret), traj = ppo.rollout(ts, hp)  # 5
        stats = ts.obs_stats  # this iteration's normalisation throughout, as the rollout used
        norm = lambda o: ppo._normalize(stats, o)
        key, k_seed, k_imag, k_buf, k_pi, k_v, k_r, k_q, k_m = jax.random.split(key, 9)
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        # 6: imagined partial trajectories from states of each trajectory, model and policy of iteration k
        imag = jax.tree.map(flat, self.imagine_from(ts.params, qs.model_params,
                                                    self.seed_states(traj["obs"], k_seed), k_imag))
        # 7: real and imagined transitions into D (raw observation units)
        raw = lambda x: x * jnp.sqrt(stats.var + 1e-8) + stats.mean if pc.normalize_obs else x
        real = {"obs": flat(traj["raw_obs"]), "action": self._env_action(flat(traj["action"])),
                "reward": flat(traj["raw_reward"]), "next_obs": flat(traj["raw_next_obs"]),
                "terminal": flat(traj["terminal"])}
        new = {"obs": raw(imag["obs"]), "action": self._env_action(imag["action"]), "reward": imag["reward"],
               "next_obs": raw(imag["next_obs"]), "terminal": imag["terminal"]}
        buffer = qs.buffer.add(jax.tree.map(lambda a, b: jnp.concatenate([a, b]), real, new), k_buf)
        # 8: Â' with Q_φk and V_ηk
        adv = q_advantage(self.q(qs.q_params, traj["obs"], self._env_action(traj["action"])), traj["value"],
                          traj["done"], hp["gamma"], hp["gae_lambda"])
        i_v = ppo.critic.apply(ts.params["critic"], imag["obs"]).reshape((c.imagine_steps, -1))
        i_q = self.q(qs.q_params, imag["obs"], self._env_action(imag["action"])).reshape(i_v.shape)
        i_adv = q_advantage(i_q, i_v, jnp.zeros_like(i_v), hp["gamma"], hp["gae_lambda"])
        cat = lambda a, b: jnp.concatenate([a, b])
        batch = {"obs": cat(flat(traj["obs"]), imag["obs"]), "action": cat(flat(traj["action"]), imag["action"]),
                 "logp": cat(flat(traj["logp"]), imag["logp"]), "adv": cat(adv.reshape(-1), i_adv.reshape(-1)),
                 "next_obs": cat(norm(flat(traj["raw_next_obs"])), imag["next_obs"]),
                 "reward": cat(flat(traj["raw_reward"]), imag["reward"]),
                 "terminal": cat(flat(traj["terminal"]), imag["terminal"])}
        # 9, 10: policy (KL early stop), then V
        actor, a_opt, pi_m = self.policy_epochs(ts.params["actor"], ts.opt_state["actor"], batch, k_pi,
                                                sch["policy_lr"], sch["clip_eps"], sch["kl_max"], pc.update_epochs)
        critic, c_opt, v_loss = self.value_epochs(ts.params["critic"], ts.opt_state["critic"], batch, k_v,
                                                  sch["value_lr"], hp["gamma"], c.value_epochs)
        params = {"actor": actor, "critic": critic}
        # 11: R_k from D
        n_new = batch["adv"].shape[0]
        n_train = c.train_set or max(c.batch, n_new - n_new % c.batch)
        r_k = buffer.sample(k_r, n_train)
        r_k = r_k | {"obs": norm(r_k["obs"]), "next_obs": norm(r_k["next_obs"])}

        # 12, 13: Q towards r + γ(1 − d) Q_targ(s', ã'), ã' ~ the updated policy; Polyak after every Q step
        def q_step(carry, mb):
            qp, qt, s, k = carry
            k, k_a = jax.random.split(k)
            a2, _ = self._act(params, mb["next_obs"], k_a)
            y = mb["reward"] + hp["gamma"] * (1.0 - mb["terminal"]) * self.q(qt, mb["next_obs"], self._env_action(a2))
            loss = lambda qp: jnp.mean((self.q(qp, mb["obs"], mb["action"]) - jax.lax.stop_gradient(y)) ** 2)
            val, g = jax.value_and_grad(loss)(qp)
            u, s = self._q_tx.update(g, s, qp)
            qp = optax.apply_updates(qp, u)
            return (qp, polyak_update(qt, qp, c.polyak), s, k), val

        def q_epoch(carry, k):
            return jax.lax.scan(q_step, carry, _minibatches(k, r_k, n_train // c.batch))

        k_q, k_qa = jax.random.split(k_q)
        (q_params, q_target, q_opt, _), q_loss = jax.lax.scan(
            q_epoch, (qs.q_params, qs.q_target, qs.q_opt, k_qa), jax.random.split(k_q, c.q_epochs))

        # 14: the dynamics model, MSE of the next observation (3.2.11) and of the reward (ours), on R_k
        def m_step(carry, mb):
            p, s = carry

            def loss(p):
                nxt, r = self.predict(p, mb["obs"], mb["action"])
                return jnp.mean((nxt - mb["next_obs"]) ** 2) + jnp.mean((r - mb["reward"]) ** 2)

            val, g = jax.value_and_grad(loss)(p)
            u, s = self._m_tx.update(g, s, p)
            return (optax.apply_updates(p, u), s), val

        def m_epoch(carry, k):
            return jax.lax.scan(m_step, carry, _minibatches(k, r_k, n_train // c.batch))

        (m_params, m_opt), m_loss = jax.lax.scan(m_epoch, (qs.model_params, qs.model_opt),
                                                 jax.random.split(k_m, c.model_epochs))
        metrics = {"policy_loss": pi_m["policy_loss"], "clip_frac": pi_m["clip_frac"],
                   "approx_kl": jnp.nanmax(pi_m["kl"]), "epochs_run": pi_m["epochs_run"], "value_loss": v_loss,
                   "q_loss": q_loss.mean(), "model_loss": m_loss.mean(), "policy_lr": sch["policy_lr"],
                   "clip_eps": sch["clip_eps"]}
        if sch["kl_max"] is not None:
            metrics["kl_threshold"] = jnp.asarray(sch["kl_max"], jnp.float32)
        metrics |= ppo.episode_metrics(ts, last_ret)
        if pc.normalize_obs:
            stats = stats.update(traj["raw_obs"].reshape((pc.batch_size, -1)))
        base = TrainState(params, {"actor": a_opt, "critic": c_opt}, stats, env_state, key, ts.update + 1, ep_ret,
                          last_ret)
        return QPPOState(base, q_params, q_target, q_opt, m_params, m_opt, buffer), metrics

    def _update_legacy(self, qs: QPPOState, hp: dict | None = None) -> tuple[QPPOState, dict]:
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
