"""elbow1: 1-DoF elbow exoskeleton with payload, admittance control stack as pure functions.

Joints: `elbow` (the exoskeleton's motor joint, 10°–110°) and `human_elbow`
(the wearer's forearm), coupled by a compliant cuff (a fixed tendon with
stiffness `cuff_k` N·m/rad and damping `cuff_d` N·m·s/rad).
Action: motor current command (1,) in A, clipped to ±`max_current_a`;
motor torque = `kt_gear` (N·m/A, torque constant × gear ratio) × current,
minus smooth static friction (`static_friction_nm`); viscous friction is the
joint damping. The wearer's own muscle torque (N·m) is `state.info["human_torque"]`,
set with `with_human_torque(state, tau)` before a step.

Observation (6,): exo angle (rad), exo velocity (rad/s), human angle (rad),
human velocity (rad/s), interaction torque (N·m, positive when the wearer
pushes the exoskeleton towards flexion), motor current (A).

The control stack of the research document, each a pure function of arrays:
`inverse_dynamics_simple`, `inverse_dynamics_full`, `admittance_filter_step`
(bilinear-discretised Y(s) = 1/(M·s + D)), `safety`, `velocity_loop`,
`current_control`, and `admittance_controller` chaining them.

Gradients: joint limits run MJX's constraint solver while-loop; differentiate
rollouts w.r.t. the admittance parameters in forward mode (`jax.jacfwd`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_models.base import ASSETS, MjxRobot, State, batched_in_axes

_XML_PATH = ASSETS / "elbow1.xml"
GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class Elbow1Config:
    payload_kg: float = 0.0  # the study's conditions: 0 and 1.1 kg
    payload_r_m: float = 0.3  # payload lever arm: J_p = m_p·r² = 0.09·m_p
    j_exo: float = 0.21  # J_E, kg·m², exoskeleton link + reflected motor inertia
    link_mass_kg: float = 0.6
    link_com_m: float = 0.12
    viscous_nms: float = 0.02  # viscous friction, N·m·s/rad
    static_friction_nm: float = 0.1
    friction_velocity_scale: float = 0.02  # rad/s
    kt_gear: float = 3.0  # N·m/A
    max_current_a: float = 4.0
    forearm_mass_kg: float = 1.2
    forearm_com_m: float = 0.15
    human_damping_nms: float = 0.1
    cuff_k: float = 50.0  # N·m/rad
    cuff_d: float = 1.0  # N·m·s/rad
    range_deg: tuple[float, float] = (10.0, 110.0)
    max_velocity: float = 4.7  # rad/s, the safety clamp
    velocity_gain: float = 1.0  # A per rad/s, the P velocity loop
    admittance_dt: float = 0.002  # T, s
    init_angle_deg: float = 30.0
    ctrl_dt: float = 0.002
    sim_dt: float = 0.002
    solver_iterations: int = 2
    ls_iterations: int = 4


def default_config() -> Elbow1Config:
    return Elbow1Config()


@struct.dataclass
class AdmittanceParams:
    """Admittance Y(s) = 1/(M·s + D): M (kg·m²), D (N·m·s/rad), scalars."""

    M: jax.Array
    D: jax.Array


def default_admittance(payload_kg) -> AdmittanceParams:
    """The study's hand-tuned filter: M = 0.1 + 0.09·m_p, D = 0.01."""
    payload_kg = jnp.asarray(payload_kg, jnp.float32)
    return AdmittanceParams(M=0.1 + 0.09 * payload_kg, D=jnp.full_like(payload_kg, 0.01))


# -- the control stack, pure functions -----------------------------------------
def inverse_dynamics_simple(theta_ddot, payload_kg, j_exo: float = 0.21, k_payload: float = 0.09):
    """τ = (J_E + J_p)·θ̈ with J_p = 0.09·m_p (the study's constants); N·m."""
    return (j_exo + k_payload * payload_kg) * theta_ddot


def inverse_dynamics_full(config: Elbow1Config, theta, theta_dot, theta_ddot, payload_kg):
    """Inertia, gravity, viscous and smooth static friction torque of the exo link + payload; N·m."""
    c = config
    inertia = c.j_exo + payload_kg * c.payload_r_m**2
    gravity = GRAVITY * (c.link_mass_kg * c.link_com_m + payload_kg * c.payload_r_m) * jnp.sin(theta)
    friction = c.viscous_nms * theta_dot + c.static_friction_nm * jnp.tanh(theta_dot / c.friction_velocity_scale)
    return inertia * theta_ddot + gravity + friction


def admittance_filter_step(params: AdmittanceParams, omega_prev, tau_prev, tau, T: float):
    """Bilinear (Tustin) discretisation of Y(s) = 1/(M·s + D).

    ω[n] = −((−2M + D·T)/(2M + D·T))·ω[n−1] + T/(2M + D·T)·(τ[n] + τ[n−1]);
    returns ω[n] in rad/s.
    """
    M, D = params.M, params.D
    den = 2.0 * M + D * T
    return -((-2.0 * M + D * T) / den) * omega_prev + (T / den) * (tau + tau_prev)


def safety(omega_ref, theta, max_velocity: float = 4.7, lo: float = np.deg2rad(10), hi: float = np.deg2rad(110)):
    """Clamp the velocity reference to ±max_velocity and stop it at the joint limits."""
    omega = jnp.clip(omega_ref, -max_velocity, max_velocity)
    blocked = ((theta >= hi) & (omega > 0)) | ((theta <= lo) & (omega < 0))
    return jnp.where(blocked, 0.0, omega)


def velocity_loop(omega_ref, omega, gain: float = 1.0):
    """P velocity loop: current reference (A) = gain·(ω_ref − ω)."""
    return gain * (omega_ref - omega)


def current_control(current_ref, max_current: float):
    """Ideal current loop with saturation: the delivered current (A)."""
    return jnp.clip(current_ref, -max_current, max_current)


class Elbow1(MjxRobot):
    name = "elbow1"

    def _build_xml(self, c: Elbow1Config) -> str:
        link_icom = c.link_mass_kg * 0.32**2 / 12.0  # a 0.32 m bar
        link_axis = link_icom + c.link_mass_kg * c.link_com_m**2
        armature = c.j_exo - link_axis
        if armature <= 0:
            raise ValueError(f"j_exo={c.j_exo} is smaller than the link's own inertia {link_axis:.4f} kg·m²")
        fa_icom = c.forearm_mass_kg * 0.27**2 / 12.0
        fmt = {
            "range_lo": c.range_deg[0], "range_hi": c.range_deg[1], "armature": armature,
            "viscous": c.viscous_nms, "link_com": c.link_com_m, "link_mass": c.link_mass_kg,
            "link_icom": link_icom, "payload_r": c.payload_r_m,
            "payload_mass": max(c.payload_kg, 1e-6), "human_damping": c.human_damping_nms,
            "fa_com": c.forearm_com_m, "fa_mass": c.forearm_mass_kg, "fa_icom": fa_icom,
            "cuff_k": c.cuff_k, "cuff_d": c.cuff_d, "kt_gear": c.kt_gear,
        }
        return _XML_PATH.read_text().format(**fmt)

    def __init__(self, config: Elbow1Config | None = None):
        super().__init__(config or default_config())

    def interaction_torque(self, data: mjx.Data) -> jax.Array:
        """Torque (N·m, scalar) the cuff applies to the exo link; > 0 pushes it towards flexion."""
        c = self.config
        return c.cuff_k * self.sensor(data, "cuff_deflection")[0] + c.cuff_d * self.sensor(
            data, "cuff_deflection_rate"
        )[0]

    def _obs(self, data: mjx.Data, current) -> jax.Array:
        return jnp.stack(
            [
                self.sensor(data, "encoder")[0],
                self.sensor(data, "velocity")[0],
                self.sensor(data, "human_angle")[0],
                self.sensor(data, "human_velocity")[0],
                self.interaction_torque(data),
                current,
            ]
        ).astype(jnp.float32)

    def reset_with(self, model: mjx.Model, rng: jax.Array) -> State:
        del rng  # deterministic start; tasks randomise the human's motion instead
        q0 = jnp.full(2, np.deg2rad(self.config.init_angle_deg), jnp.float32)
        data = self.make_data(model, q0)
        zero = jnp.zeros((), jnp.float32)
        info = {"human_torque": zero, "current": zero}
        metrics = {"reward/transparency": zero, "interaction_torque": zero}
        return State(data, self._obs(data, zero), zero, zero, metrics, info)

    def step_with(self, model: mjx.Model, state: State, action: jax.Array) -> State:
        """One control period: motor current command (1,) A → new state."""
        c = self.config
        current = current_control(jnp.reshape(jnp.asarray(action, jnp.float32), (-1,))[0], c.max_current_a)
        tau_h = state.info["human_torque"]

        def ctrl_fn(d):
            # static friction of the drive, as an equivalent current on the motor actuator
            fric = c.static_friction_nm * jnp.tanh(d.qvel[0] / c.friction_velocity_scale) / c.kt_gear
            qfrc = d.qfrc_applied.at[1].set(tau_h)
            return jnp.reshape(current - fric, (1,)), qfrc

        data = self.substep(model, state.data, ctrl_fn)
        tau_int = self.interaction_torque(data)
        transparency = -(tau_int**2)
        info = {**state.info, "current": current}
        metrics = {"reward/transparency": transparency, "interaction_torque": tau_int}
        return state.replace(
            data=data, obs=self._obs(data, current), reward=transparency,
            done=self.done_if_diverged(data), metrics=metrics, info=info,
        )

    # -- the closed loop ----------------------------------------------------
    def admittance_init(self) -> dict:
        """Filter state for `admittance_controller`: previous ω_ref and τ."""
        zero = jnp.zeros((), jnp.float32)
        return {"omega": zero, "tau": zero}

    def admittance_controller(self, params: AdmittanceParams, filt: dict, obs: jax.Array, extra_torque=0.0):
        """Interaction torque (+ `extra_torque`, e.g. predicted torque) → admittance filter →
        safety → P velocity loop → current command. Returns (current (1,), new filter state)."""
        c = self.config
        theta, omega = obs[0], obs[1]
        tau = obs[4] + extra_torque
        omega_ref = admittance_filter_step(params, filt["omega"], filt["tau"], tau, c.admittance_dt)
        lo, hi = np.deg2rad(c.range_deg[0]), np.deg2rad(c.range_deg[1])
        omega_safe = safety(omega_ref, theta, c.max_velocity, lo, hi)
        current = current_control(velocity_loop(omega_safe, omega, c.velocity_gain), c.max_current_a)
        return current[None], {"omega": omega_ref, "tau": tau}


def with_human_torque(state: State, tau) -> State:
    """Set the wearer's muscle torque (N·m) applied during the next step."""
    return state.replace(info={**state.info, "human_torque": jnp.asarray(tau, jnp.float32)})


def payloads(robot: Elbow1, payload_kg) -> tuple[mjx.Model, mjx.Model]:
    """Batched model for payload masses (n,) kg; returns (model, in_axes) for `vmap`."""
    payload_kg = jnp.atleast_1d(jnp.asarray(payload_kg, jnp.float32))
    concrete = not isinstance(payload_kg, jax.core.Tracer)
    if payload_kg.ndim != 1 or (concrete and bool(jnp.any(payload_kg < 0))):
        raise ValueError(f"payload_kg must be a 1-D array of non-negative masses, got {payload_kg}")
    m = robot.mjx_model
    body = robot.mj_model.body("payload").id
    body_mass = jnp.tile(m.body_mass, (payload_kg.shape[0], 1)).at[:, body].set(jnp.maximum(payload_kg, 1e-6))
    return batched_in_axes(m, {"body_mass": body_mass})
