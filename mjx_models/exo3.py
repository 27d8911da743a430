"""exo3: 3-DoF soft pneumatic cable-driven upper-limb exoskeleton with the human arm inside.

Joints (qpos order): shoulder flexion, shoulder abduction, elbow flexion (rad).
Action: net pressure command per joint in psi, clipped to ±`max_pressure_psi`
(the sign picks the agonist or antagonist fluidic muscle).
Actuator chain per control step: command → transport delay (`delay_s`) →
first-order pressure dynamics (`pressure_tau_s`) → cable tension → joint torque
(`torque_per_psi`, N·m/psi) minus smooth Coulomb cable friction (N·m).
The study reports torques in psi-equivalent; `torque_per_psi` is our assumed
conversion (the study gives none).

Observation (18,): encoders q (3, rad), joint velocities (3, rad/s), three
3-axis gyroscopes at the biceps brachii, deltoideus medius and deltoideus
anterior electrode sites (9, deg/s, saturated at ±250 dps), line pressures
(3, psi).

Users: `users(robot, height_cm, mass_kg, load_kg)` returns a batched
`mjx.Model` with per-user segment masses, lengths and inertias (Winter's
tables) and its `in_axes`; `jax.vmap(robot.step_with, in_axes=(in_axes, 0, 0))`
then simulates every user at once.

Gradients: joint limits make MJX run its constraint solver's while-loop, which
reverse mode cannot differentiate; differentiate rollouts in forward mode
(`jax.jacfwd`), which is what the tests check against finite differences.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_models.anthropometrics import arm_segments
from mjx_models.base import ASSETS, MjxRobot, State, batched_in_axes

_XML_PATH = ASSETS / "exo3.xml"
JOINTS = ("shoulder_flexion", "shoulder_abduction", "elbow_flexion")
GYRO_SITES = ("gyro_biceps", "gyro_delt_med", "gyro_delt_ant")
GYRO_RANGE_DPS = 250.0


@dataclasses.dataclass(frozen=True)
class Exo3Config:
    height_cm: float = 172.0
    mass_kg: float = 70.0
    load_kg: float = 0.0  # hand load: the study used 0, 1 and 2 kg
    joint_damping: float = 0.5  # human passive joint damping, N·m·s/rad
    max_pressure_psi: float = 40.0
    torque_per_psi: tuple[float, float, float] = (1.0, 1.0, 0.6)  # N·m/psi
    pressure_tau_s: float = 0.05
    delay_s: float = 0.02
    cable_friction_nm: float = 0.3
    friction_velocity_scale: float = 0.05  # rad/s, smoothness of tanh Coulomb friction
    kp: float = 32.0  # psi/rad, the study's PD gains
    kd: float = 4.5  # psi·s/rad
    init_qpos_deg: tuple[float, float, float] = (0.0, 0.0, 10.0)
    init_noise_deg: float = 0.0
    ctrl_dt: float = 0.002  # the encoders' 500 Hz
    sim_dt: float = 0.002
    solver_iterations: int = 2
    ls_iterations: int = 4


def default_config() -> Exo3Config:
    return Exo3Config()


@struct.dataclass
class PDGains:
    """PD gains per joint: kp (3,) psi/rad, kd (3,) psi·s/rad."""

    kp: jax.Array
    kd: jax.Array


class Exo3(MjxRobot):
    name = "exo3"

    def _build_xml(self, config: Exo3Config) -> str:
        seg = arm_segments(config.height_cm / 100.0, config.mass_kg)
        ua, fa, ha = seg["upper_arm"], seg["forearm"], seg["hand"]
        fmt = {
            "joint_damping": config.joint_damping,
            "ua_mass": ua["mass"], "ua_com_neg": -ua["com"], "ua_len_neg": -ua["length"],
            "ua_half_neg": -ua["length"] / 2, "ua_sixth_neg": -ua["length"] / 6,
            "ua_inertia": " ".join(f"{v:.6g}" for v in ua["inertia"]),
            "fa_mass": fa["mass"], "fa_com_neg": -fa["com"], "fa_len_neg": -fa["length"],
            "fa_half_neg": -fa["length"] / 2,
            "fa_inertia": " ".join(f"{v:.6g}" for v in fa["inertia"]),
            "ha_mass": ha["mass"], "ha_com_neg": -ha["com"],
            "ha_inertia": " ".join(f"{v:.6g}" for v in ha["inertia"]),
            "load_mass": max(config.load_kg, 1e-6),
        }
        return _XML_PATH.read_text().format(**fmt)

    def __init__(self, config: Exo3Config | None = None):
        super().__init__(config or default_config())
        m = self.mj_model
        self._body = {n: m.body(n).id for n in ("upper_arm", "forearm", "hand", "load")}
        self._site = {n: m.site(n).id for n in ("imu_biceps", "imu_delt_ant", "imu_delt_med", "hand_load")}
        self._delay_steps = int(round(self.config.delay_s / self.config.ctrl_dt))
        self._qpos_limits = jnp.asarray(m.jnt_range, jnp.float32)

    # -- pure controller pieces ---------------------------------------------
    def default_gains(self) -> PDGains:
        c = self.config
        return PDGains(kp=jnp.full(3, c.kp, jnp.float32), kd=jnp.full(3, c.kd, jnp.float32))

    def gravity_torque(self, model: mjx.Model, data: mjx.Data, qpos: jax.Array) -> jax.Array:
        """Joint torques (3,) N·m that hold the arm (and load) of `model` still at `qpos`."""
        d = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel))
        d = mjx.kinematics(model, d)
        d = mjx.com_pos(model, d)
        d = mjx.com_vel(model, d)
        return mjx.rne(model, d).qfrc_bias

    def pd_control(
        self,
        model: mjx.Model,
        state: State,
        q_ref: jax.Array,
        qd_ref: jax.Array | float = 0.0,
        gains: PDGains | None = None,
        gravity_model: mjx.Model | None = None,
    ) -> jax.Array:
        """The study's PD law with feed-forward gravity compensation, in psi (3,).

        u = Kp·(q_ref − q) + Kd·(qd_ref − qd) + g(q_ref) / torque_per_psi, clipped.
        `gravity_model` is the controller's model of the user (default: `model`).
        """
        gains = gains or self.default_gains()
        d = state.data
        g = self.gravity_torque(gravity_model or model, d, q_ref)
        u = gains.kp * (q_ref - d.qpos) + gains.kd * (qd_ref - d.qvel)
        u = u + g / jnp.asarray(self.config.torque_per_psi)
        p = self.config.max_pressure_psi
        return jnp.clip(u, -p, p)

    # -- environment ----------------------------------------------------------
    def _obs(self, data: mjx.Data, pressure: jax.Array) -> jax.Array:
        gyro = jnp.concatenate([self.sensor(data, s) for s in GYRO_SITES])
        gyro = jnp.clip(jnp.rad2deg(gyro), -GYRO_RANGE_DPS, GYRO_RANGE_DPS)
        return jnp.concatenate([data.qpos, data.qvel, gyro, pressure]).astype(jnp.float32)

    def reset_with(self, model: mjx.Model, rng: jax.Array) -> State:
        c = self.config
        q0 = jnp.deg2rad(jnp.asarray(c.init_qpos_deg, jnp.float32))
        q0 = q0 + jnp.deg2rad(c.init_noise_deg) * jax.random.normal(rng, (3,))
        q0 = jnp.clip(q0, self._qpos_limits[:, 0], self._qpos_limits[:, 1])
        data = self.make_data(model, q0)
        pressure = jnp.zeros(3, jnp.float32)
        info = {
            "pressure": pressure,
            "cmd_buffer": jnp.zeros((self._delay_steps, 3), jnp.float32),
            "q_ref": q0,
        }
        zero = jnp.zeros((), jnp.float32)
        metrics = {"reward/tracking": zero, "tracking_error_deg": zero}
        return State(data, self._obs(data, pressure), zero, zero, metrics, info)

    def step_with(self, model: mjx.Model, state: State, action: jax.Array) -> State:
        """One control period: pressure commands (3,) psi → new state."""
        c = self.config
        u = jnp.clip(jnp.asarray(action, jnp.float32), -c.max_pressure_psi, c.max_pressure_psi)
        buf = state.info["cmd_buffer"]
        if self._delay_steps:
            u_now, buf = buf[0], jnp.concatenate([buf[1:], u[None]], axis=0)
        else:
            u_now = u
        alpha = 1.0 - np.exp(-c.ctrl_dt / c.pressure_tau_s)
        pressure = state.info["pressure"] + alpha * (u_now - state.info["pressure"])
        k = jnp.asarray(c.torque_per_psi, jnp.float32)

        def ctrl_fn(d):
            friction = c.cable_friction_nm * jnp.tanh(d.qvel / c.friction_velocity_scale)
            return k * pressure - friction, d.qfrc_applied

        data = self.substep(model, state.data, ctrl_fn)
        err = data.qpos - state.info["q_ref"]
        tracking = -jnp.sum(err**2)
        metrics = {
            "reward/tracking": tracking,
            "tracking_error_deg": jnp.rad2deg(jnp.sqrt(jnp.mean(err**2))),
        }
        info = {**state.info, "pressure": pressure, "cmd_buffer": buf}
        return state.replace(
            data=data,
            obs=self._obs(data, pressure),
            reward=tracking,
            done=self.done_if_diverged(data),
            metrics=metrics,
            info=info,
        )


def users(robot: Exo3, height_cm, mass_kg, load_kg=None) -> tuple[mjx.Model, mjx.Model]:
    """Batched model for users of given heights (cm) and masses (kg), shape (n,) each.

    Returns (model, in_axes) for `jax.vmap(robot.step_with, in_axes=(in_axes, 0, 0))`.
    `load_kg` (n,) sets each user's hand load (default: the robot's config).
    """
    height_cm = jnp.atleast_1d(jnp.asarray(height_cm, jnp.float32))
    mass_kg = jnp.atleast_1d(jnp.asarray(mass_kg, jnp.float32))
    if height_cm.shape != mass_kg.shape or height_cm.ndim != 1:
        raise ValueError(f"height_cm {height_cm.shape} and mass_kg {mass_kg.shape} must be equal 1-D shapes")
    n = height_cm.shape[0]
    if load_kg is None:
        load_kg = jnp.full(n, robot.config.load_kg, jnp.float32)
    load_kg = jnp.broadcast_to(jnp.asarray(load_kg, jnp.float32), (n,))
    concrete = not isinstance(height_cm, jax.core.Tracer)
    if concrete and (bool(jnp.any(height_cm < 100)) or bool(jnp.any(height_cm > 230))):
        raise ValueError("height_cm must be a body height in centimetres (100–230)")
    seg = arm_segments(height_cm / 100.0, mass_kg)
    m = robot.mjx_model
    b, s = robot._body, robot._site
    zeros = jnp.zeros(n)

    def col(x):  # (n,) -> (n, 3) position along -z
        return jnp.stack([zeros, zeros, -x], axis=-1)

    body_mass = jnp.tile(m.body_mass, (n, 1))
    body_ipos = jnp.tile(m.body_ipos, (n, 1, 1))
    body_inertia = jnp.tile(m.body_inertia, (n, 1, 1))
    body_pos = jnp.tile(m.body_pos, (n, 1, 1))
    site_pos = jnp.tile(m.site_pos, (n, 1, 1))
    for name in ("upper_arm", "forearm", "hand"):
        sg = seg[name]
        body_mass = body_mass.at[:, b[name]].set(sg["mass"])
        body_ipos = body_ipos.at[:, b[name]].set(col(sg["com"]))
        body_inertia = body_inertia.at[:, b[name]].set(jnp.stack(sg["inertia"], axis=-1))
    body_mass = body_mass.at[:, b["load"]].set(jnp.maximum(load_kg, 1e-6))
    body_pos = body_pos.at[:, b["forearm"]].set(col(seg["upper_arm"]["length"]))
    body_pos = body_pos.at[:, b["hand"]].set(col(seg["forearm"]["length"]))
    body_pos = body_pos.at[:, b["load"]].set(col(seg["hand"]["com"]))
    ua_len = seg["upper_arm"]["length"]
    site_pos = site_pos.at[:, s["imu_biceps"], 2].set(-ua_len / 2)
    site_pos = site_pos.at[:, s["imu_delt_ant"], 2].set(-ua_len / 6)
    site_pos = site_pos.at[:, s["imu_delt_med"], 2].set(-ua_len / 6)
    site_pos = site_pos.at[:, s["hand_load"], 2].set(-seg["hand"]["com"])
    fields = {
        "body_mass": body_mass,
        "body_ipos": body_ipos,
        "body_inertia": body_inertia,
        "body_pos": body_pos,
        "site_pos": site_pos,
    }
    return batched_in_axes(m, fields)
