"""episode_returns: whole-episode returns that a diverging post-termination state cannot spoil."""

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from learners.rl_eval import episode_returns


@struct.dataclass
class _State:
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    t: jax.Array


class _DivergesAfterDone:
    """Reward 1 per step, done at step 3; stepping a done state gives NaN (like physics run past a fall)."""

    def reset(self, key):
        return _State(jnp.zeros(1), jnp.zeros(()), jnp.zeros(()), jnp.zeros(()))

    def step(self, s, action):
        t = s.t + 1
        bad = s.done > 0
        return _State(jnp.where(bad, jnp.nan, s.obs + action), jnp.where(bad, jnp.nan, 1.0),
                      jnp.where(t >= 3, 1.0, 0.0), t)


def test_episode_returns_ignore_steps_after_done_even_if_nan():
    rets, lengths = jax.jit(lambda k: episode_returns(_DivergesAfterDone(), lambda o: jnp.ones(1), k, 10))(
        jax.random.split(jax.random.PRNGKey(0), 2))
    np.testing.assert_array_equal(rets, [3.0, 3.0])
    np.testing.assert_array_equal(lengths, [3.0, 3.0])
