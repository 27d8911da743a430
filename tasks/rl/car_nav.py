"""Car navigation with obstacles on `diffdrive`: drive to a target, avoid obstacles. Two environments:

`CarNavThesis` (`car_nav`): the thesis's appendix B, as read (docs/s4_laparoscope.md, "The thesis's environments").
Arena ±`bound_m` (0.95 m); 7 obstacles that are sensed, not felt (the car can drive into one); start at the
centre with a random heading. Observation (23,) = 9 + 2n: collision level (1, {0, 1, 2, 3}), previous action
(2, [−1, 1]), obstacle positions (2n, m, x0 y0 x1 y1 …), car heading (1, rad), direction to the target (1, rad,
the world-frame bearing atan2(Δy, Δx)), car position (2, m), target position (2, m). Action (2,) in [−1, 1] →
left, right wheel speeds × `max_wheel_speed`. Collision level (`collision_level`): how far the car's bumper is
inside the nearest obstacle, p = −min clearance — 0 if p ≤ 0 (no contact), 1 if 0 < p ≤ 0.02 m, 2 if
0.02 < p ≤ 0.05 m, 3 (critical) beyond. Early terminations: a car coordinate below −0.95 or above +0.95, or
collision level 3. Reward (`thesis_car_reward`): −50 on an early termination, else −0.5·level + (80 if
d_t ≤ 0.05 m, else 0.05·(2.7 − d_t) if d_t ≤ d_{t−1}, else −0.04); reaching does not end the episode; at most
`episode_steps` (400, 20 s at 50 ms: the thesis gives no length).

`CarNav` (`car_nav_shaped`, the behaviour before the thesis variant and the recorded S4 car result):
Observation (12 + 3n,) for n obstacles: collision flag (1), clearances (n, m), previous action (2), obstacle
− position (2n, m), orientation cos/sin yaw (2), unit direction to the target (2), distance to it (1, m),
position (2, m), target (2, m). Action (2,) in [-1, 1] → wheel speeds × `max_wheel_speed`.
Reward: 10 × progress towards the target (m) − `collision_cost` per step in contact − 0.01 per step;
+10 and the episode ends within `reach_m` of the target; at most `episode_steps` steps (20 s at 50 ms).

In both `info["collisions"]` counts the steps in contact, `info["reached"]` flags the target reached this step.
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


def collision_level(clearances: jax.Array, depths_m=(0.0, 0.02, 0.05)) -> jax.Array:
    """The collision level {0, 1, 2, 3} of the car: how many of `depths_m` the deepest overlap with an obstacle,
    p = −min(clearances) (m), exceeds — 0 without contact (p ≤ 0), 3 the critical collision."""
    p = jnp.max(-clearances, initial=-jnp.inf)
    return sum((p > t).astype(jnp.float32) for t in depths_m)


def thesis_car_reward(d: jax.Array, d_prev: jax.Array, level: jax.Array, terminated: jax.Array,
                      reach_m: float = 0.05) -> jax.Array:
    """Appendix B: −50 on an early termination, else −0.5·level + (80 if d ≤ reach_m, else 0.05·(2.7 − d) if
    d ≤ d_prev, else −0.04) (d in m; the reaching case takes precedence over the two progress cases)."""
    moving = jnp.where(d <= d_prev, 0.05 * (2.7 - d), -0.04)
    r = -0.5 * level + jnp.where(d <= reach_m, 80.0, moving)
    return jnp.where(terminated, -50.0, r).astype(jnp.float32)


class CarNavThesis(Env):
    """The car environment of the thesis's appendix B (see the module docstring)."""

    discrete = False

    def __init__(self, n_obstacles: int = 7, episode_steps: int = 400, reach_m: float = 0.05,
                 bound_m: float = 0.95, collision_depths_m: tuple[float, float, float] = (0.0, 0.02, 0.05),
                 target_box_m: float = 0.9, target_min_m: float = 0.5, robot: DiffDrive | None = None):
        self.robot = robot or DiffDrive(DiffDriveConfig(n_obstacles=n_obstacles, arena_m=bound_m,
                                                        obstacle_contact=False))
        self.n = self.robot.config.n_obstacles
        self.episode_steps, self.reach_m, self.bound_m = episode_steps, reach_m, bound_m
        self.depths = tuple(collision_depths_m)
        self.target_box_m, self.target_min_m = target_box_m, target_min_m
        c = self.robot.config
        self._keep_out = c.body_radius_m + c.obstacle_radius_m + 0.15  # obstacle centres from start and target

    def layout(self, rng: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(heading, target (2,), obstacles (n, 2)): the target uniform in the ±`target_box_m` square at least
        `target_min_m` from the start (the origin), each obstacle uniform in the ±`bound_m` square with its
        centre at least body + obstacle radius + 0.15 m from the start and from the target (the first valid of
        16 / 64 candidates)."""
        k_yaw, k_t, k_o = jax.random.split(rng, 3)
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        cand = jax.random.uniform(k_t, (16, 2), minval=-self.target_box_m, maxval=self.target_box_m)
        target = cand[jnp.argmax(jnp.linalg.norm(cand, axis=-1) >= self.target_min_m)]
        cand = jax.random.uniform(k_o, (max(64, 4 * self.n), 2), minval=-self.bound_m, maxval=self.bound_m)
        ok = (jnp.linalg.norm(cand, axis=-1) >= self._keep_out) & \
             (jnp.linalg.norm(cand - target, axis=-1) >= self._keep_out)
        obstacles = cand[jnp.argsort((~ok).astype(jnp.int32), stable=True)[: self.n]]
        return yaw, target, obstacles

    def _obs(self, data, prev_action):
        p = data.qpos[:2]
        target = data.mocap_pos[0, :2]
        yaw = yaw_from_quat(data.qpos[3:7])  # the state now (the sensor lags a substep)
        level = collision_level(self.robot.clearances(data), self.depths)
        to_t = target - p
        bearing = jnp.arctan2(to_t[1], to_t[0])
        pieces = [level[None], prev_action, data.mocap_pos[1:, :2].ravel(), yaw[None], bearing[None], p, target]
        return jnp.concatenate(pieces).astype(jnp.float32), jnp.linalg.norm(to_t), level

    def reset(self, rng: jax.Array) -> State:
        return self.reset_to(*self.layout(rng))

    def reset_to(self, yaw: jax.Array, target: jax.Array, obstacles: jax.Array) -> State:
        """An episode from the centre heading `yaw` (rad), the target at `target` (2,) and the obstacles at
        `obstacles` (n, 2)."""
        rs = self.robot.reset_to(self.robot.mjx_model, yaw, target, obstacles if self.n else None)
        obs, dist, level = self._obs(rs.data, jnp.zeros(2))
        zero = jnp.zeros((), jnp.float32)
        info = {**episode_info(), "distance": dist, "prev_action": jnp.zeros(2), "collision_level": level,
                "collisions": zero, "reached": zero, "out_of_bounds": zero, "critical": zero}
        return State(rs, obs, zero, zero, {"distance": dist}, info)

    def step(self, state: State, action: jax.Array) -> State:
        a = jnp.clip(action, -1.0, 1.0)
        rs = self.robot.step(state.pipeline_state, a * self.robot.config.max_wheel_speed)
        obs, dist, level = self._obs(rs.data, a)
        out = jnp.any(jnp.abs(rs.data.qpos[:2]) > self.bound_m)
        critical = level >= 3
        terminated = out | critical
        reward = thesis_car_reward(dist, state.info["distance"], level, terminated, self.reach_m)
        f32 = jnp.float32
        info = {**state.info, "distance": dist, "prev_action": a, "collision_level": level,
                "collisions": state.info["collisions"] + (level > 0), "reached": (dist <= self.reach_m).astype(f32),
                "out_of_bounds": out.astype(f32), "critical": critical.astype(f32)}
        info, done = count_step(info, terminated | (rs.done > 0), self.episode_steps)
        return State(rs, obs, reward, done, {**state.metrics, "distance": dist}, info)

    @property
    def observation_size(self) -> int:
        return 9 + 2 * self.n

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "mjx"
