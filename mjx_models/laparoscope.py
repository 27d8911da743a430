"""laparoscope: roll, pitch and insertion joints about a remote centre of motion (RCM).

Action: joint target velocities (3,) — roll, pitch (rad/s), insertion (m/s) —
clipped to ±`max_velocity`; velocity actuators (gain `kv_*`) with torque/force
limits of 200 N·m / N track them.
Observation (9,): target xyz (m), tip xyz (m), current joint target velocities (3).
The target is a mocap body placed at reset at the tip position of a random
joint configuration inside `target_range`, so every target is reachable.
Reward: −distance tip→target (m); `metrics["distance"]` too.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_models.base import ASSETS, MjxRobot, State

_XML_PATH = ASSETS / "laparoscope.xml"
RCM = np.array([0.0, 0.0, 0.22])


@dataclasses.dataclass(frozen=True)
class LaparoscopeConfig:
    tip_offset_m: float = 0.05  # tip depth below the RCM at zero insertion
    max_velocity: tuple[float, float, float] = (0.5, 0.5, 0.05)
    kv_rot: float = 100.0
    kv_lin: float = 500.0
    target_range: tuple[tuple[float, float], ...] = ((-0.6, 0.6), (-0.6, 0.6), (0.01, 0.14))
    init_qpos: tuple[float, float, float] = (0.0, 0.0, 0.02)
    ctrl_dt: float = 0.02
    sim_dt: float = 0.002
    solver_iterations: int = 2
    ls_iterations: int = 4


def default_config() -> LaparoscopeConfig:
    return LaparoscopeConfig()


def tip_position(qpos, tip_offset_m: float = 0.05):
    """Analytic forward kinematics: tip xyz (m) for qpos (roll, pitch, insertion)."""
    roll, pitch, ins = qpos[..., 0], qpos[..., 1], qpos[..., 2]
    depth = tip_offset_m + ins
    # world <- Rx(roll) <- Ry(pitch) applied to (0, 0, -depth)
    x = -depth * jnp.sin(pitch)
    z0 = -depth * jnp.cos(pitch)
    y = -z0 * jnp.sin(roll)
    z = z0 * jnp.cos(roll)
    return jnp.stack([x, y, z], axis=-1) + jnp.asarray(RCM, jnp.float32)


class Laparoscope(MjxRobot):
    name = "laparoscope"

    def _build_xml(self, c: LaparoscopeConfig) -> str:
        return _XML_PATH.read_text().format(tip_offset=c.tip_offset_m, kv_rot=c.kv_rot, kv_lin=c.kv_lin)

    def __init__(self, config: LaparoscopeConfig | None = None):
        super().__init__(config or default_config())
        self._vmax = jnp.asarray(self.config.max_velocity, jnp.float32)
        rng = np.asarray(self.config.target_range, np.float32)
        self._target_lo, self._target_hi = jnp.asarray(rng[:, 0]), jnp.asarray(rng[:, 1])

    def _obs(self, data: mjx.Data) -> jax.Array:
        return jnp.concatenate(
            [self.sensor(data, "target_position"), self.sensor(data, "tip_position"), data.ctrl]
        ).astype(jnp.float32)

    def reset_with(self, model: mjx.Model, rng: jax.Array) -> State:
        q_target = jax.random.uniform(rng, (3,), minval=self._target_lo, maxval=self._target_hi)
        return self.reset_to(model, q_target)

    def reset_to(self, model: mjx.Model, q_target: jax.Array) -> State:
        """Reset with the target at the tip position of joint configuration `q_target` (3,)."""
        target = tip_position(q_target, self.config.tip_offset_m)
        data = mjx.make_data(model)
        data = data.replace(
            qpos=jnp.asarray(self.config.init_qpos, jnp.float32),
            mocap_pos=data.mocap_pos.at[0].set(target),
        )
        data = mjx.forward(model, data)
        dist = jnp.linalg.norm(target - self.sensor(data, "tip_position"))
        metrics = {"reward/distance": -dist, "distance": dist}
        zero = jnp.zeros((), jnp.float32)
        info = {"target_qpos": q_target}
        return State(data, self._obs(data), zero, zero, metrics, info)

    def step_with(self, model: mjx.Model, state: State, action: jax.Array) -> State:
        """One control period: joint target velocities (3,) → new state."""
        ctrl = jnp.clip(jnp.asarray(action, jnp.float32), -self._vmax, self._vmax)
        data = self.substep(model, state.data, lambda d: (ctrl, d.qfrc_applied))
        dist = jnp.linalg.norm(self.sensor(data, "target_position") - self.sensor(data, "tip_position"))
        metrics = {"reward/distance": -dist, "distance": dist}
        return state.replace(
            data=data, obs=self._obs(data), reward=-dist,
            done=self.done_if_diverged(data), metrics=metrics,
        )
