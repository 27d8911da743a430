"""diffdrive: two-wheeled differential-drive robot (TurtleBot3-like), optional obstacle field.

Action: wheel angular velocities (2,) [left, right] in rad/s, clipped to
±`max_wheel_speed`; velocity actuators with a torque limit track them.
Forward speed v = r·(ω_l + ω_r)/2, yaw rate = r·(ω_r − ω_l)/track.
Obstacles: `n_obstacles` vertical capsules (mocap bodies) placed at reset in
the arena, away from the start; they collide with the robot's bumper.
Collision sensing is analytic: clearance_i = |p − o_i| − (r_robot + r_obstacle). With
`obstacle_contact=False` the obstacles are sensed only (no contact forces: the robot can drive into them, so
how deep it is in one can be measured, as the thesis's car environment needs).

Observation (8 + 3·n_obstacles,): x, y (m), cos yaw, sin yaw, forward speed
(m/s), yaw rate (rad/s), target − position (2, m), obstacle − position
(2·n, m), clearances (n, m).
Reward: −distance to the target (m) − `collision_penalty` while colliding.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from mujoco import mjx

from mjx_models.base import ASSETS, MjxRobot, State

_XML_PATH = ASSETS / "diffdrive.xml"
_OBSTACLE = (
    '    <body name="obstacle{i}" mocap="true" pos="{x} 0 {half_h}">\n'
    '      <geom name="obstacle{i}" type="capsule" size="{r} {half_h}" contype="0" conaffinity="{conaffinity}"'
    ' rgba="0.8 0.3 0.2 1"/>\n    </body>'
)


@dataclasses.dataclass(frozen=True)
class DiffDriveConfig:
    wheel_radius_m: float = 0.033
    track_m: float = 0.16
    body_radius_m: float = 0.09
    chassis_mass_kg: float = 1.0
    max_wheel_speed: float = 6.67  # rad/s: 0.22 m/s, the TurtleBot3 Burger's top speed
    kv: float = 0.5  # N·m·s/rad
    max_torque_nm: float = 1.5
    n_obstacles: int = 0
    obstacle_radius_m: float = 0.1
    obstacle_contact: bool = True  # False: obstacles are sensed (clearances) but exert no contact force
    arena_m: float = 2.0  # half-width of the square arena
    target_min_m: float = 0.5
    collision_penalty: float = 1.0
    ctrl_dt: float = 0.05
    sim_dt: float = 0.005
    solver_iterations: int = 4
    ls_iterations: int = 4


def default_config() -> DiffDriveConfig:
    return DiffDriveConfig()


def yaw_from_quat(q):
    """Heading (rad) of a (w, x, y, z) quaternion."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class DiffDrive(MjxRobot):
    name = "diffdrive"

    def _build_xml(self, c: DiffDriveConfig) -> str:
        obstacles = "\n".join(
            _OBSTACLE.format(i=i, x=2 * c.arena_m + i, r=c.obstacle_radius_m, half_h=0.15,
                             conaffinity=2 if c.obstacle_contact else 0)
            for i in range(c.n_obstacles)
        )
        return _XML_PATH.read_text().format(
            arena=c.arena_m + 1.0, wheel_r=c.wheel_radius_m, chassis_mass=c.chassis_mass_kg,
            body_r=c.body_radius_m, bumper_z=c.body_radius_m + 0.004 - c.wheel_radius_m + 0.0,
            caster_z=c.wheel_radius_m - 0.01, half_track=c.track_m / 2, kv=c.kv,
            max_torque=c.max_torque_nm, obstacles=obstacles,
        )

    def __init__(self, config: DiffDriveConfig | None = None):
        super().__init__(config or default_config())

    def _sample_xy(self, rng, n, r_min):
        """n points (n, 2) in the arena at distance ≥ r_min from the origin."""
        k1, k2 = jax.random.split(rng)
        ang = jax.random.uniform(k1, (n,), minval=-jnp.pi, maxval=jnp.pi)
        rad = jax.random.uniform(k2, (n,), minval=r_min, maxval=self.config.arena_m)
        return jnp.stack([rad * jnp.cos(ang), rad * jnp.sin(ang)], axis=-1)

    def clearances(self, data: mjx.Data) -> jax.Array:
        """Distance (n_obstacles,) m between the robot's bumper and each obstacle surface."""
        c = self.config
        p = data.qpos[:2]
        obst = data.mocap_pos[1:, :2]
        return jnp.linalg.norm(obst - p, axis=-1) - (c.body_radius_m + c.obstacle_radius_m)

    def _obs(self, data: mjx.Data) -> jax.Array:
        yaw = yaw_from_quat(self.sensor(data, "orientation"))
        p = self.sensor(data, "position")[:2]
        v = self.sensor(data, "velocity")[0]
        w = self.sensor(data, "gyro")[2]
        pieces = [p, jnp.stack([jnp.cos(yaw), jnp.sin(yaw), v, w]), data.mocap_pos[0, :2] - p]
        pieces += [(data.mocap_pos[1:, :2] - p).ravel(), self.clearances(data)]
        return jnp.concatenate(pieces).astype(jnp.float32)

    def _reward(self, data: mjx.Data):
        dist = jnp.linalg.norm(data.mocap_pos[0, :2] - data.qpos[:2])
        collision = jnp.any(self.clearances(data) < 0).astype(jnp.float32)
        metrics = {
            "reward/distance": -dist,
            "reward/collision": -self.config.collision_penalty * collision,
            "distance": dist,
            "collision": collision,
        }
        return metrics["reward/distance"] + metrics["reward/collision"], metrics

    def reset_with(self, model: mjx.Model, rng: jax.Array) -> State:
        c = self.config
        k_yaw, k_target, k_obst = jax.random.split(rng, 3)
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        target = self._sample_xy(k_target, 1, c.target_min_m)[0]
        obst = None
        if c.n_obstacles:
            clear = c.body_radius_m + c.obstacle_radius_m + 0.15
            obst = self._sample_xy(k_obst, c.n_obstacles, clear)
            # push obstacles that would sit on the target away from it, radially from the target
            d = obst - target
            dn = jnp.linalg.norm(d, axis=-1, keepdims=True)
            obst = jnp.where(dn < clear, target + d / jnp.maximum(dn, 1e-6) * clear, obst)
        return self.reset_to(model, yaw, target, obst)

    def reset_to(self, model: mjx.Model, yaw: jax.Array, target: jax.Array, obstacles: jax.Array | None = None,
                 ) -> State:
        """Reset at the origin heading `yaw` (rad), the target at xy `target` (2,) and the obstacles at xy
        `obstacles` (n_obstacles, 2) (None: where the model puts them, outside the arena)."""
        data = mjx.make_data(model)
        qpos = data.qpos.at[3].set(jnp.cos(yaw / 2)).at[6].set(jnp.sin(yaw / 2))
        mocap = data.mocap_pos.at[0, :2].set(target)
        if obstacles is not None:
            mocap = mocap.at[1:, :2].set(obstacles).at[1:, 2].set(0.15)
        data = mjx.forward(model, data.replace(qpos=qpos, mocap_pos=mocap))
        reward, metrics = self._reward(data)
        zero = jnp.zeros((), jnp.float32)
        return State(data, self._obs(data), zero, zero, metrics, {})

    def step_with(self, model: mjx.Model, state: State, action: jax.Array) -> State:
        """One control period: wheel speeds (2,) rad/s → new state."""
        w = self.config.max_wheel_speed
        ctrl = jnp.clip(jnp.asarray(action, jnp.float32), -w, w)
        data = self.substep(model, state.data, lambda d: (ctrl, d.qfrc_applied))
        reward, metrics = self._reward(data)
        return state.replace(
            data=data, obs=self._obs(data), reward=reward,
            done=self.done_if_diverged(data), metrics=metrics,
        )
