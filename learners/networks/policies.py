"""Actor-critic networks for PPO and Q-PPO: MLP torsos, Gaussian or categorical heads, a Q(s, a) critic.

`make_ppo_networks` returns flax modules whose `apply(params, obs (..., O))` give
  actor:  logits (..., A) for discrete actions; for continuous ones (mean (..., A), log_std), with
          distribution "normal": a state-independent learned log_std (A,), the action clipped to [-1, 1];
          distribution "tanh_mean": the same with a tanh output layer (mean = tanh(MLP)), rllab's
          GaussianMLPPolicy(output_nonlinearity=tanh) as the FES study used it;
          distribution "tanh_normal" (Brax's `NormalTanhDistribution`): the torso outputs 2A numbers, loc and a
          pre-softplus scale, std = softplus(·) + 0.001 (state-dependent), the action tanh of the sample;
  critic: V(s) (...,).
`Policy` holds the pure distribution functions (sample, log-prob, entropy, mode, postprocess) for each head.
For "tanh_normal", samples and log-probs are of the pre-tanh action (Brax's "raw_action"); log-probs carry the
tanh Jacobian and the entropy is the Gaussian's plus the log-Jacobian at one sample (Brax's estimate).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

ACTIVATIONS = {"tanh": nn.tanh, "relu": nn.relu, "elu": nn.elu, "swish": nn.swish}
INITS = ("orthogonal", "lecun_uniform")
DISTRIBUTIONS = ("normal", "tanh_mean", "tanh_normal")
MIN_STD = 1e-3  # Brax's NormalTanhDistribution min_std


def _dense(n: int, scale: float, init: str = "orthogonal") -> nn.Dense:
    kernel = nn.initializers.orthogonal(scale) if init == "orthogonal" else nn.initializers.lecun_uniform()
    return nn.Dense(n, kernel_init=kernel, bias_init=nn.initializers.zeros)


class MLP(nn.Module):
    """Hidden layers then a linear output of `out` units: orthogonal init (purejaxrl style; `out_scale` for the
    output layer) or lecun_uniform on every layer (Brax's default, `out_scale` unused)."""

    hidden: Sequence[int]
    out: int
    activation: str = "tanh"
    out_scale: float = 1.0
    weight_init: str = "orthogonal"

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for h in self.hidden:
            x = act(_dense(h, np.sqrt(2.0), self.weight_init)(x))
        return _dense(self.out, self.out_scale, self.weight_init)(x)


class Actor(nn.Module):
    hidden: Sequence[int]
    action_size: int
    discrete: bool
    activation: str = "tanh"
    init_log_std: float = 0.0
    distribution: str = "normal"
    weight_init: str = "orthogonal"

    @nn.compact
    def __call__(self, obs):
        squash = not self.discrete and self.distribution == "tanh_normal"
        out = MLP(self.hidden, self.action_size * (2 if squash else 1), self.activation, out_scale=0.01,
                  weight_init=self.weight_init)(obs)
        if self.discrete:
            return out
        if squash:
            loc, raw_scale = jnp.split(out, 2, axis=-1)
            return loc, jnp.log(jax.nn.softplus(raw_scale) + MIN_STD)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        return (jnp.tanh(out) if self.distribution == "tanh_mean" else out), log_std


class Critic(nn.Module):
    """V(s) (...,); with `action_size` > 0 it is Q(s, a) on the concatenated [obs, action]."""

    hidden: Sequence[int]
    activation: str = "tanh"
    weight_init: str = "orthogonal"

    @nn.compact
    def __call__(self, x):
        return MLP(self.hidden, 1, self.activation, weight_init=self.weight_init)(x)[..., 0]


def tanh_log_det_jacobian(x):
    """log |d tanh(x) / dx| = log(1 − tanh²x), computed stably (Brax's TanhBijector)."""
    return 2.0 * (np.log(2.0) - x - jax.nn.softplus(-2.0 * x))


@dataclasses.dataclass(frozen=True)
class Policy:
    """Distribution functions of an actor's output `dist` (logits, or (mean, log_std)).

    `sample` and `log_prob` work on the policy's own action (for "tanh_normal" the pre-tanh one);
    `postprocess` turns it into what the environment gets (index, clip to [-1, 1], or tanh)."""

    discrete: bool
    distribution: str = "normal"

    @property
    def squash(self) -> bool:
        return not self.discrete and self.distribution == "tanh_normal"

    def sample(self, dist, key):
        if self.discrete:
            return jax.random.categorical(key, dist)
        mean, log_std = dist
        return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)

    def log_prob(self, dist, action):
        if self.discrete:
            logp = jax.nn.log_softmax(dist)
            return jnp.take_along_axis(logp, action[..., None].astype(jnp.int32), -1)[..., 0]
        mean, log_std = dist
        z = (action - mean) * jnp.exp(-log_std)
        logp = -0.5 * z**2 - log_std - 0.5 * np.log(2 * np.pi)
        if self.squash:
            logp = logp - tanh_log_det_jacobian(action)
        return jnp.sum(logp, axis=-1)

    def entropy(self, dist, key=None):
        """Entropy (...,); for "tanh_normal" the Gaussian's plus log|J| at one sample drawn with `key`."""
        if self.discrete:
            logp = jax.nn.log_softmax(dist)
            return -jnp.sum(jnp.exp(logp) * logp, axis=-1)
        mean, log_std = dist
        ent = jnp.broadcast_to(log_std + 0.5 * np.log(2 * np.pi * np.e), mean.shape)
        if self.squash:
            if key is None:
                raise ValueError("the tanh_normal entropy estimate needs a key")
            ent = ent + tanh_log_det_jacobian(self.sample(dist, key))
        return jnp.sum(ent, axis=-1)

    def mode(self, dist):
        return jnp.argmax(dist, axis=-1) if self.discrete else dist[0]

    def postprocess(self, action):
        """The environment's action for the policy's `action`."""
        if self.discrete:
            return action
        return jnp.tanh(action) if self.squash else jnp.clip(action, -1.0, 1.0)


def make_ppo_networks(action_size: int, discrete: bool, actor_hidden: Sequence[int] = (64, 64),
                      critic_hidden: Sequence[int] = (64, 64), activation: str = "tanh",
                      init_log_std: float = 0.0, distribution: str = "normal",
                      weight_init: str = "orthogonal") -> tuple[Actor, Critic, Policy]:
    """(actor, critic, policy) for an environment with `action_size` actions."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation {activation!r} unknown; choose one of {sorted(ACTIVATIONS)}")
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"distribution {distribution!r} unknown; choose one of {DISTRIBUTIONS}")
    if weight_init not in INITS:
        raise ValueError(f"weight_init {weight_init!r} unknown; choose one of {INITS}")
    actor = Actor(tuple(actor_hidden), action_size, discrete, activation, init_log_std, distribution, weight_init)
    return actor, Critic(tuple(critic_hidden), activation, weight_init), Policy(discrete, distribution)
