"""Car navigation with obstacles (the thesis's appendix B) on `diffdrive`: drive to a target, avoid obstacles.

Observation (12 + 3n,) for n obstacles: collision flag (1), clearances (n, m), previous action (2), obstacle
− position (2n, m), orientation cos/sin yaw (2), unit direction to the target (2), distance to it (1, m),
position (2, m), target (2, m). Action (2,) in [-1, 1] → wheel speeds × `max_wheel_speed`.
Reward: 10 × progress towards the target (m) − `collision_cost` per step in contact − 0.01 per step;
+10 and the episode ends within `reach_m` of the target; at most `episode_steps` steps (20 s at 50 ms).
`info["collisions"]` counts the steps in contact, `info["reached"]` flags success.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_models.diffdrive import DiffDrive, DiffDriveConfig, yaw_from_quat
from tasks.rl.base import Env, State, count_step, episode_info


class CarNav(Env):
    discrete = False

    def __init__(self, n_obstacles: int = 4, episode_steps: int = 400, reach_m: float = 0.15,
                 collision_cost: float = 0.5, robot: DiffDrive | None = None):
        self.robot = robot or DiffDrive(DiffDriveConfig(n_obstacles=n_obstacles))
        self.n = self.robot.config.n_obstacles
        self.episode_steps, self.reach_m, self.collision_cost = episode_steps, reach_m, collision_cost

    def _obs(self, data, prev_action):
        r = self.robot
        p = data.qpos[:2]
        target = data.mocap_pos[0, :2]
        yaw = yaw_from_quat(r.sensor(data, "orientation"))
        clear = r.clearances(data)
        to_t = target - p
        dist = jnp.linalg.norm(to_t)
        pieces = [jnp.any(clear < 0).astype(jnp.float32)[None], clear, prev_action,
                  (data.mocap_pos[1:, :2] - p).ravel(), jnp.stack([jnp.cos(yaw), jnp.sin(yaw)]),
                  to_t / jnp.maximum(dist, 1e-6), dist[None], p, target]
        return jnp.concatenate(pieces).astype(jnp.float32), dist, jnp.any(clear < 0)

    def reset(self, rng: jax.Array) -> State:
        rs = self.robot.reset(rng)
        obs, dist, _ = self._obs(rs.data, jnp.zeros(2))
        zero = jnp.zeros((), jnp.float32)
        info = {**episode_info(), "distance": dist, "prev_action": jnp.zeros(2), "collisions": zero,
                "reached": zero}
        return State(rs, obs, zero, zero, {"distance": dist}, info)

    def step(self, state: State, action: jax.Array) -> State:
        a = jnp.clip(action, -1.0, 1.0)
        rs = self.robot.step(state.pipeline_state, a * self.robot.config.max_wheel_speed)
        obs, dist, hit = self._obs(rs.data, a)
        reached = dist < self.reach_m
        reward = 10.0 * (state.info["distance"] - dist) - self.collision_cost * hit - 0.01 + 10.0 * reached
        info = {**state.info, "distance": dist, "prev_action": a,
                "collisions": state.info["collisions"] + hit, "reached": reached.astype(jnp.float32)}
        info, done = count_step(info, reached | (rs.done > 0), self.episode_steps)
        return State(rs, obs, reward.astype(jnp.float32), done, {**state.metrics, "distance": dist}, info)

    @property
    def observation_size(self) -> int:
        return 12 + 3 * self.n

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "mjx"
