"""Evaluation of a policy on a Brax-interface environment: returns and lengths of whole episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def episode_returns(env, policy, keys: jax.Array, max_steps: int) -> tuple[jax.Array, jax.Array]:
    """Run one episode per key (vmapped) with `policy(obs) -> action` for at most `max_steps` steps.

    Returns (returns (n,), lengths (n,)): rewards summed until the environment's first `done`. A finished
    episode's state is held (not stepped on): physics run on past a termination can diverge (Brax's
    inverted_double_pendulum gives NaN rewards within its 1000 steps), and a NaN times a zero mask is NaN.
    """

    def one(key):
        def body(carry, _):
            s, ret, length, alive = carry
            nxt = env.step(s, policy(s.obs))
            ret = ret + jnp.where(alive > 0, nxt.reward, 0.0)
            length = length + alive
            s = jax.tree.map(lambda a, b: jnp.where(alive > 0, a, b), nxt, s)
            return (s, ret, length, alive * (1.0 - nxt.done)), None

        zero = jnp.zeros(())
        (_, ret, length, _), _ = jax.lax.scan(body, (env.reset(key), zero, zero, jnp.ones(())), None,
                                              length=max_steps)
        return ret, length

    return jax.vmap(one)(keys)
