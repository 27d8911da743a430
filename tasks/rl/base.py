"""What the RL environments share: Brax's `Env`/`State`, and the episode step counter."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

__all__ = ["Env", "State", "count_step"]


def count_step(info: dict, terminated: jax.Array, max_steps: int) -> tuple[dict, jax.Array]:
    """Advance `info["step_count"]`; return (info, done), `info["truncation"]` = 1 where only the limit ended it."""
    steps = info["step_count"] + 1
    limit = steps >= max_steps
    terminated = terminated.astype(jnp.float32)
    truncation = jnp.where(limit, 1.0 - terminated, 0.0)
    done = jnp.maximum(terminated, limit.astype(jnp.float32))
    return {**info, "step_count": steps, "truncation": truncation}, done


def episode_info() -> dict:
    """The counters `count_step` expects in a fresh episode's info."""
    return {"step_count": jnp.zeros((), jnp.int32), "truncation": jnp.zeros((), jnp.float32)}
