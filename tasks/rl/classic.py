"""gymnax's CartPole-v1 and MountainCar-v0 behind the Brax `Env` interface (the thesis's test environments)."""

from __future__ import annotations

import gymnax
import jax
import jax.numpy as jnp

from tasks.rl.base import Env, State


class GymnaxEnv(Env):
    """A gymnax environment as a Brax `Env`; discrete actions are integer indices (`discrete = True`).

    `pipeline_state` holds gymnax's env state; `info["key"]` the key its step consumes. gymnax's own
    time limit (500 steps for CartPole-v1, 200 for MountainCar-v0) ends episodes with `info["truncation"] = 1`.
    """

    discrete = True

    def __init__(self, env_id: str):
        self.env_id = env_id
        self._env, self._params = gymnax.make(env_id)

    def reset(self, rng: jax.Array) -> State:
        k_reset, k_next = jax.random.split(rng)
        obs, env_state = self._env.reset_env(k_reset, self._params)
        zero = jnp.zeros((), jnp.float32)
        return State(env_state, obs.astype(jnp.float32), zero, zero, {}, {"key": k_next, "truncation": zero})

    def step(self, state: State, action: jax.Array) -> State:
        key, k_step = jax.random.split(state.info["key"])
        obs, env_state, reward, _, _ = self._env.step_env(k_step, state.pipeline_state, action, self._params)
        terminated = self._env.is_terminated(env_state, self._params)
        truncated = self._env.is_truncated(env_state, self._params) & ~terminated
        done = (terminated | truncated).astype(jnp.float32)
        info = {**state.info, "key": key, "truncation": truncated.astype(jnp.float32)}
        return State(env_state, obs.astype(jnp.float32), reward.astype(jnp.float32), done, state.metrics, info)

    @property
    def observation_size(self) -> int:
        return int(self._env.observation_space(self._params).shape[0])

    @property
    def action_size(self) -> int:
        return int(self._env.num_actions)

    @property
    def backend(self) -> str:
        return "gymnax"

    @property
    def max_steps(self) -> int:
        return int(self._params.max_steps_in_episode)
