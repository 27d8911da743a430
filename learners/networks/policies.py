"""Actor-critic networks for PPO and Q-PPO: MLP torsos, Gaussian or categorical heads, a Q(s, a) critic.

`make_ppo_networks` returns flax modules whose `apply(params, obs (..., O))` give
  actor:  (mean (..., A), log_std (A,)) for continuous actions, logits (..., A) for discrete ones;
  critic: V(s) (...,).
`Policy` holds the pure distribution functions (sample, log-prob, entropy, mode) for either head.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

ACTIVATIONS = {"tanh": nn.tanh, "relu": nn.relu, "elu": nn.elu}


def _dense(n: int, scale: float) -> nn.Dense:
    return nn.Dense(n, kernel_init=nn.initializers.orthogonal(scale), bias_init=nn.initializers.zeros)


class MLP(nn.Module):
    """Hidden layers then a linear output of `out` units (orthogonal init, purejaxrl style)."""

    hidden: Sequence[int]
    out: int
    activation: str = "tanh"
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for h in self.hidden:
            x = act(_dense(h, np.sqrt(2.0))(x))
        return _dense(self.out, self.out_scale)(x)


class Actor(nn.Module):
    hidden: Sequence[int]
    action_size: int
    discrete: bool
    activation: str = "tanh"
    init_log_std: float = 0.0

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, self.action_size, self.activation, out_scale=0.01)(obs)
        if self.discrete:
            return out
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        return out, log_std


class Critic(nn.Module):
    """V(s) (...,); with `action_size` > 0 it is Q(s, a) on the concatenated [obs, action]."""

    hidden: Sequence[int]
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x):
        return MLP(self.hidden, 1, self.activation)(x)[..., 0]


@dataclasses.dataclass(frozen=True)
class Policy:
    """Distribution functions of an actor's output `dist` (logits, or (mean, log_std))."""

    discrete: bool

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
        return jnp.sum(-0.5 * z**2 - log_std - 0.5 * np.log(2 * np.pi), axis=-1)

    def entropy(self, dist):
        if self.discrete:
            logp = jax.nn.log_softmax(dist)
            return -jnp.sum(jnp.exp(logp) * logp, axis=-1)
        mean, log_std = dist
        return jnp.broadcast_to(jnp.sum(log_std + 0.5 * np.log(2 * np.pi * np.e)), mean.shape[:-1])

    def mode(self, dist):
        return jnp.argmax(dist, axis=-1) if self.discrete else dist[0]


def make_ppo_networks(action_size: int, discrete: bool, actor_hidden: Sequence[int] = (64, 64),
                      critic_hidden: Sequence[int] = (64, 64), activation: str = "tanh",
                      init_log_std: float = 0.0) -> tuple[Actor, Critic, Policy]:
    """(actor, critic, policy) for an environment with `action_size` actions."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation {activation!r} unknown; choose one of {sorted(ACTIVATIONS)}")
    actor = Actor(tuple(actor_hidden), action_size, discrete, activation, init_log_std)
    return actor, Critic(tuple(critic_hidden), activation), Policy(discrete)
