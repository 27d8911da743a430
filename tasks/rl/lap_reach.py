"""Laparoscope reaching (the thesis): steer the tip to a random target inside the workspace.

Observation (9,): target xyz (m), tip xyz (m), joint target velocities (3,) (the `laparoscope` model's).
Action (3,) in [-1, 1] → joint target velocities × `max_velocity` (roll, pitch rad/s; insertion m/s).
Reward (the thesis's): 0.05 + 0.1·e^(−d) when the tip got closer to the target, −0.05 when it got farther,
+200 and the episode ends when d < `reach_m` (0.015 m); at most `episode_steps` (1400) steps.
Targets: the tip position of a random joint configuration (new each episode); `REGIONS` split the
workspace into four roll/pitch quadrants for the success-rate evaluation (`reset_in_region`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_models.laparoscope import Laparoscope
from tasks.rl.base import Env, State, count_step, episode_info

REGIONS = ("roll- pitch-", "roll- pitch+", "roll+ pitch-", "roll+ pitch+")


class LapReach(Env):
    discrete = False

    def __init__(self, episode_steps: int = 1400, reach_m: float = 0.015, robot: Laparoscope | None = None):
        self.robot = robot or Laparoscope()
        self.episode_steps, self.reach_m = episode_steps, reach_m
        self.vmax = jnp.asarray(self.robot.config.max_velocity, jnp.float32)
        lo_hi = jnp.asarray(self.robot.config.target_range, jnp.float32)
        self._lo, self._hi = lo_hi[:, 0], lo_hi[:, 1]

    def _start(self, q_target: jax.Array) -> State:
        rs = self.robot.reset_to(self.robot.mjx_model, q_target)
        d = jnp.linalg.norm(rs.obs[:3] - rs.obs[3:6])
        zero = jnp.zeros((), jnp.float32)
        info = {**episode_info(), "distance": d, "reached": zero}
        return State(rs, rs.obs, zero, zero, {"distance": d}, info)

    def reset(self, rng: jax.Array) -> State:
        return self._start(jax.random.uniform(rng, (3,), minval=self._lo, maxval=self._hi))

    def reset_in_region(self, rng: jax.Array, region: int) -> State:
        """A target in quadrant `region` of `REGIONS` (bit 1: roll sign, bit 0: pitch sign)."""
        u = jax.random.uniform(rng, (3,))
        signs = jnp.stack([jnp.where(region // 2 == 1, 1.0, -1.0), jnp.where(region % 2 == 1, 1.0, -1.0)])
        rp = signs * (0.1 + 0.9 * u[:2]) * self._hi[:2]  # |angle| at least 10 % of the range: inside the quadrant
        ins = self._lo[2] + u[2] * (self._hi[2] - self._lo[2])
        return self._start(jnp.concatenate([rp, ins[None]]))

    def step(self, state: State, action: jax.Array) -> State:
        rs = self.robot.step(state.pipeline_state, jnp.clip(action, -1.0, 1.0) * self.vmax)
        d = jnp.linalg.norm(rs.obs[:3] - rs.obs[3:6])
        closer = d < state.info["distance"]
        reached = d < self.reach_m
        reward = jnp.where(closer, 0.05 + 0.1 * jnp.exp(-d), -0.05) + 200.0 * reached
        info, done = count_step({**state.info, "distance": d, "reached": reached.astype(jnp.float32)},
                                reached | (rs.done > 0), self.episode_steps)
        return State(rs, rs.obs, reward.astype(jnp.float32), done, {**state.metrics, "distance": d}, info)

    @property
    def observation_size(self) -> int:
        return 9

    @property
    def action_size(self) -> int:
        return 3

    @property
    def backend(self) -> str:
        return "mjx"
