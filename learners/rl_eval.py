"""Evaluation of a policy on a Brax-interface environment: returns and lengths of whole episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def episode_returns(env, policy, keys: jax.Array, max_steps: int) -> tuple[jax.Array, jax.Array]:
    """Run one episode per key (vmapped) with `policy(obs) -> action` for at most `max_steps` steps.

    Returns (returns (n,), lengths (n,)): rewards summed until the environment's first `done`.
    """

    def one(key):
        def body(carry, _):
            s, ret, length, alive = carry
            s = env.step(s, policy(s.obs))
            ret = ret + alive * s.reward
            length = length + alive
            return (s, ret, length, alive * (1.0 - s.done)), None

        zero = jnp.zeros(())
        (_, ret, length, _), _ = jax.lax.scan(body, (env.reset(key), zero, zero, jnp.ones(())), None,
                                              length=max_steps)
        return ret, length

    return jax.vmap(one)(keys)
