"""The elbow exoskeleton's transparency test on `elbow1`, as a differentiable rollout.

A wearer model flexes and extends the elbow `cycles` times (a PD "muscle" tracking a raised-cosine
reference between `lo_deg` and `hi_deg`, compensating its own forearm's gravity) while carrying a payload.
The exoskeleton runs the research document's chain each 2 ms step: measured interaction torque
(+ feed-forward torque: the inverse-dynamics torque of the link and payload, or a prediction of it) →
admittance filter → safety → P velocity loop → motor current. Control disabled = zero current.

A condition is a dict of () arrays: payload_kg, control_on (0/1) and, optionally, payload_hat_kg (the
payload the controller believes — from a classifier — default: the true one).

`rollout(robot, params, cond, protocol, feedforward)` returns per-step traces (T,);
`transparency(traces)` is the RMS interaction torque (N·m) over the moving samples — the document's
figure of merit; `objective(...)` adds a smoothness term for tuning.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_models import elbow1 as E

# feed-forward torque model: (carry, tau_id (), ) -> (torque fed to the filter (), carry)
Feedforward = tuple[Callable[[], object], Callable[[object, jax.Array], tuple[jax.Array, object]]]


@dataclasses.dataclass(frozen=True)
class Protocol:
    cycles: int = 10  # flexion + extension movements
    period_s: float = 2.0  # one flexion and extension
    lo_deg: float = 20.0
    hi_deg: float = 100.0
    human_kp: float = 20.0  # N·m/rad, the wearer's "muscle" stiffness about the reference
    human_kd: float = 1.0  # N·m·s/rad
    moving_rad_s: float = 0.2  # |wearer velocity| above which a sample counts as moving
    smooth_weight: float = 0.05  # N·m per A/step of RMS current change, in the tuning objective
    accel_cutoff_hz: float = 10.0  # first-order low-pass on the differenced velocity (θ̈ estimate)
    # where the feed-forward torque enters: "filter" (the document: added to the admittance filter's input)
    # or "current" (added to the motor current as τ/kt — the place for it when, as on elbow1, the torque
    # sensor is the cuff and measures the wearer's torque alone)
    feedforward_to: str = "current"

    def __post_init__(self):
        if self.feedforward_to not in ("filter", "current"):
            raise ValueError(f"feedforward_to must be 'filter' or 'current', got {self.feedforward_to!r}")

    @property
    def duration_s(self) -> float:
        return self.cycles * self.period_s


def reference(t, p: Protocol):
    """The wearer's intended elbow angle (rad) at time t (s): raised cosine lo → hi → lo per period."""
    lo, hi = np.deg2rad(p.lo_deg), np.deg2rad(p.hi_deg)
    return lo + (hi - lo) * 0.5 * (1.0 - jnp.cos(2.0 * jnp.pi * t / p.period_s))


def no_feedforward() -> Feedforward:
    return (lambda: jnp.zeros(()), lambda c, tau: (jnp.zeros(()), c))


def id_feedforward() -> Feedforward:
    """Feed the current inverse-dynamics torque (no prediction)."""
    return (lambda: jnp.zeros(()), lambda c, tau: (tau, c))


def conditions(payloads_kg, control_on=(1.0,), payload_hat_kg=None) -> dict:
    """Every payload × control_on combination as a condition batch, leaves (C,)."""
    m, on = np.meshgrid(np.asarray(payloads_kg, np.float32), np.asarray(control_on, np.float32), indexing="ij")
    c = {"payload_kg": jnp.asarray(m.ravel()), "control_on": jnp.asarray(on.ravel())}
    if payload_hat_kg is not None:
        c["payload_hat_kg"] = jnp.broadcast_to(jnp.asarray(payload_hat_kg, jnp.float32), c["payload_kg"].shape)
    return c


def _model_with_payload(robot: E.Elbow1, payload_kg):
    m = robot.mjx_model
    body = robot.mj_model.body("payload").id
    return m.tree_replace({"body_mass": m.body_mass.at[body].set(jnp.maximum(payload_kg, 1e-6))})


def rollout(robot: E.Elbow1, params: E.AdmittanceParams, cond: dict, p: Protocol = Protocol(),
            feedforward: Feedforward | None = None, ff_gain=1.0, steps: int | None = None) -> dict:
    """Run the protocol under one condition. Returns traces (T,): t, tau_int (N·m), tau_id (N·m, the
    inverse-dynamics torque of link + believed payload), tau_ff (fed forward), theta, theta_h (rad), tau_h
    (the wearer's muscle torque, N·m),
    current (A), moving (bool), diverged (bool)."""
    c = robot.config
    ff_init, ff = feedforward or id_feedforward()
    model = _model_with_payload(robot, cond["payload_kg"])
    m_hat = cond.get("payload_hat_kg", cond["payload_kg"])
    s0 = robot.reset_with(model, jax.random.PRNGKey(0))
    n = steps or int(round(p.duration_s / robot.dt))
    dt = robot.dt
    alpha = 1.0 - np.exp(-2.0 * np.pi * p.accel_cutoff_hz * dt)

    def body(carry, t):
        s, filt, ff_c, omega_prev, acc, cur_prev = carry
        theta_h, omega_h = s.obs[2], s.obs[3]
        own_gravity = E.GRAVITY * c.forearm_mass_kg * c.forearm_com_m * jnp.sin(theta_h)
        tau_h = p.human_kp * (reference(t, p) - theta_h) - p.human_kd * omega_h + own_gravity
        s = E.with_human_torque(s, tau_h)
        theta, omega = s.obs[0], s.obs[1]
        acc = acc + alpha * ((omega - omega_prev) / dt - acc)
        tau_id = E.inverse_dynamics_full(c, theta, omega, acc, m_hat)
        tau_ff, ff_c = ff(ff_c, tau_id)
        tau_ff = ff_gain * tau_ff
        if p.feedforward_to == "filter":
            cur, filt = robot.admittance_controller(params, filt, s.obs, tau_ff)
        else:
            cur, filt = robot.admittance_controller(params, filt, s.obs)
            cur = E.current_control(cur + tau_ff / c.kt_gear, c.max_current_a)
        cur = cond["control_on"] * cur
        s = robot.step_with(model, s, cur)
        out = {"t": t, "tau_int": s.obs[4], "tau_id": tau_id, "tau_ff": tau_ff, "theta": s.obs[0],
               "theta_h": s.obs[2], "tau_h": tau_h, "current": cur[0], "dcurrent": cur[0] - cur_prev,
               "moving": jnp.abs(omega_h) > p.moving_rad_s, "diverged": s.done > 0}
        return (s, filt, ff_c, omega, acc, cur[0]), out

    init = (s0, robot.admittance_init(), ff_init(), s0.obs[1], jnp.zeros(()), jnp.zeros(()))
    return jax.lax.scan(body, init, jnp.arange(n, dtype=jnp.float32) * dt)[1]


def transparency(traces: dict) -> jax.Array:
    """RMS interaction torque (N·m) over the samples where the wearer moves."""
    w = traces["moving"].astype(jnp.float32)
    return jnp.sqrt(jnp.sum(w * traces["tau_int"] ** 2) / jnp.maximum(jnp.sum(w), 1.0))


def diverged(traces: dict) -> jax.Array:
    return jnp.any(traces["diverged"]) | ~jnp.all(jnp.isfinite(traces["tau_int"]))


def objective(traces: dict, p: Protocol) -> tuple[jax.Array, dict]:
    """RMS interaction torque while moving + smooth_weight × RMS current change per step; and its parts."""
    rms = transparency(traces)
    chatter = jnp.sqrt(jnp.mean(traces["dcurrent"] ** 2))
    return rms + p.smooth_weight * chatter, {"rms_nm": rms, "chatter_a": chatter, "diverged": diverged(traces)}


def torque_streams(robot: E.Elbow1, payloads_kg, p: Protocol) -> np.ndarray:
    """Inverse-dynamics torque streams (C, T) N·m of the protocol under the hand-tuned controller with the
    inverse-dynamics feed-forward, one per payload: the torque predictor's training and test data."""
    conds = conditions(payloads_kg)

    def one(cond):
        return rollout(robot, E.default_admittance(cond["payload_kg"]), cond, p)["tau_id"]

    return np.asarray(jax.jit(jax.vmap(one))(conds))
