"""Step responses of `exo3` under the study's PD law with gravity compensation, as a differentiable rollout.

The study's criteria for its PD gains (Kp = 32, Kd = 4.5, unloaded, gravity-compensated): ≤ 5 %
overshoot and ≤ 300 ms settling. Every joint steps by `step_deg` at once from `start_deg`; a condition is
a simulated user, a dict of () arrays height_cm and mass_kg.

`rollout(robot, gains, cond, protocol)` returns the joint angles (T, 3) and the reference (3,);
`metrics(...)` the overshoot (%) and ±band settling time (s) per joint; `objective(...)` a smooth loss
whose minimum meets the criteria.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_models import exo3 as X


@dataclasses.dataclass(frozen=True)
class Protocol:
    start_deg: tuple[float, float, float] = (20.0, 20.0, 30.0)
    step_deg: float = 20.0
    duration_s: float = 0.8
    max_overshoot: float = 0.05
    max_settling_s: float = 0.3
    band: float = 0.05  # settling band, fraction of the step


def _user_model(robot: X.Exo3, cond: dict):
    model, in_axes = X.users(robot, cond["height_cm"][None], cond["mass_kg"][None])
    return jax.tree.map(lambda x, a: x if a is None else x[0], model, in_axes)


def rollout(robot: X.Exo3, gains: X.PDGains, cond: dict, p: Protocol = Protocol()) -> tuple[jax.Array, jax.Array]:
    """Joint angles (T, 3) rad after a step of every joint, and the reference (3,) rad."""
    model = _user_model(robot, cond)
    q0 = jnp.deg2rad(jnp.asarray(p.start_deg, jnp.float32))
    q_ref = q0 + np.deg2rad(p.step_deg)
    s = robot.reset_with(model, jax.random.PRNGKey(0))
    s = s.replace(data=robot.make_data(model, q0))
    s = s.replace(info={**s.info, "q_ref": q_ref})
    n = int(round(p.duration_s / robot.dt))

    def body(s, _):
        u = robot.pd_control(model, s, q_ref, 0.0, gains)
        s = robot.step_with(model, s, u)
        return s, s.data.qpos

    return jax.lax.scan(body, s, None, length=n)[1], q_ref


def _normalised_error(q, q_ref, p: Protocol):
    """(q − q_ref) / step, (T, 3): −1 at the start, 0 on target, > 0 past it."""
    return (q - q_ref) / np.deg2rad(p.step_deg)


def metrics(q, q_ref, dt: float, p: Protocol = Protocol()) -> dict:
    """overshoot (3,) %, settling_s (3,) s (last exit from the ±band, duration_s if never settled),
    meets (3,) bool: both criteria."""
    e = _normalised_error(q, q_ref, p)
    overshoot = 100.0 * jnp.maximum(jnp.max(e, axis=0), 0.0)
    outside = jnp.abs(e) > p.band
    t = (jnp.arange(q.shape[0]) + 1) * dt
    settling = jnp.max(jnp.where(outside, t[:, None], 0.0), axis=0)
    settling = jnp.where(outside[-1], p.duration_s, settling)
    meets = (overshoot <= 100 * p.max_overshoot) & (settling <= p.max_settling_s)
    return {"overshoot_pct": overshoot, "settling_s": settling, "meets": meets}


def objective(q, q_ref, dt: float, p: Protocol = Protocol()) -> tuple[jax.Array, dict]:
    """Mean squared normalised error + penalties on overshoot above the limit and on error outside the
    band after the settling deadline; and the non-smooth metrics as aux."""
    e = _normalised_error(q, q_ref, p)
    t = (jnp.arange(q.shape[0]) + 1) * dt
    ise = jnp.mean(e**2)
    over = jnp.sum(jax.nn.relu(jnp.max(e, axis=0) - 0.8 * p.max_overshoot) ** 2)
    late = jnp.mean(jnp.where(t[:, None] > 0.8 * p.max_settling_s, jax.nn.relu(jnp.abs(e) - 0.5 * p.band) ** 2, 0.0))
    loss = ise + 100.0 * over + 100.0 * late
    return loss, {**metrics(q, q_ref, dt, p), "diverged": ~jnp.all(jnp.isfinite(q))}
