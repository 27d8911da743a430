"""fes_elbow: FES-driven elbow in the horizontal plane (60°–170°), biceps and triceps.

Action: stimulation pulse widths (2,) in µs, [biceps, triceps], clipped to
[0, `max_pulse_width_us`], at fixed current and frequency.
Muscle model per muscle: smooth sigmoid recruitment curve (pulse width →
recruited fraction), first-order activation dynamics (`activation_tau_s`),
fatigue as a fitness state that falls while the muscle is active and recovers
at rest, and a Gaussian torque-angle relation. Biceps torque flexes (φ falls),
triceps torque extends (φ rises); stimulating both co-contracts. The joint's
passive stiffness pulls towards the relaxed `rest_deg` = 120°.
A spasm is the subject's own quick contraction (the FES study's): a volitional
drive (2,) ≥ 0 per muscle in `state.info["voluntary"]` (`with_voluntary`,
`voluntary_drive`) in units of the stimulated maximum (1 = full recruitment at
400 µs; a voluntary contraction can exceed what comfortable stimulation
recruits), added to the stimulated recruitment before the activation dynamics,
so it lags, fatigues and follows the torque-angle curves as the stimulated
contraction does. A scripted joint torque (N·m) in
`state.info["disturbance"]` (`with_disturbance`, `spasm_torque`) is the other
option.

Observation (7,): angle φ (rad), φ̇ (rad/s), φ̈ (rad/s²), activations (2,),
fitness (2, 1 = fresh). Units otherwise N·m, s.

Gradients: the joint limits run MJX's solver while-loop; differentiate
rollouts w.r.t. pulse widths in forward mode (`jax.jacfwd`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_models.base import ASSETS, MjxRobot, State

_XML_PATH = ASSETS / "fes_elbow.xml"
MUSCLES = ("biceps", "triceps")


@dataclasses.dataclass(frozen=True)
class FesElbowConfig:
    max_pulse_width_us: float = 400.0
    recruit_mid_us: tuple[float, float] = (180.0, 200.0)  # sigmoid midpoints
    recruit_width_us: tuple[float, float] = (40.0, 45.0)  # sigmoid widths
    max_torque_nm: tuple[float, float] = (4.0, 3.5)
    optimal_angle_deg: tuple[float, float] = (90.0, 130.0)
    torque_angle_width_rad: float = 1.0
    activation_tau_s: float = 0.08
    fatigue_tau_s: float = 40.0
    recovery_tau_s: float = 80.0
    min_fitness: float = 0.2
    stiffness_nm_per_rad: float = 2.5
    damping_nms: float = 0.5
    rest_deg: float = 120.0
    forearm_mass_kg: float = 1.8  # forearm + hand + exoskeleton shell
    forearm_com_m: float = 0.17
    init_angle_deg: float = 120.0  # relaxed
    ctrl_dt: float = 0.05  # 60 steps = 3 s episodes
    sim_dt: float = 0.005
    solver_iterations: int = 2
    ls_iterations: int = 4


def default_config() -> FesElbowConfig:
    return FesElbowConfig()


def second_subject() -> FesElbowConfig:
    """Another simulated subject: earlier biceps and later triceps recruitment, a stronger biceps, the triceps
    strongest nearer extension, a stiffer, heavier and more damped arm, faster fatigue."""
    return dataclasses.replace(default_config(), recruit_mid_us=(160.0, 220.0), recruit_width_us=(35.0, 50.0),
                               max_torque_nm=(4.6, 3.5), optimal_angle_deg=(95.0, 135.0), stiffness_nm_per_rad=3.0,
                               damping_nms=0.6, forearm_mass_kg=2.1, fatigue_tau_s=30.0)


def recruitment(pulse_width_us, mid_us, width_us, max_us: float = 400.0):
    """Recruited fraction in [0, 1] for a pulse width (µs); 0 at 0 µs, 1 at `max_us`."""
    s = jax.nn.sigmoid((pulse_width_us - mid_us) / width_us)
    s0 = jax.nn.sigmoid((0.0 - mid_us) / width_us)
    s1 = jax.nn.sigmoid((max_us - mid_us) / width_us)
    return jnp.clip((s - s0) / (s1 - s0), 0.0, 1.0)


def spasm_torque(t, onset_s, duration_s: float = 0.5, amplitude_nm: float = -3.0):
    """A volitional contraction: a raised-cosine torque pulse (N·m) starting at `onset_s`."""
    x = (t - onset_s) / duration_s
    return jnp.where((x >= 0) & (x <= 1), amplitude_nm * 0.5 * (1 - jnp.cos(2 * jnp.pi * x)), 0.0)


def voluntary_drive(t, onset_s, duration_s: float = 0.5, peak=(2.5, 0.5)):
    """A quick voluntary contraction: raised-cosine drives (2,) [biceps, triceps] from `onset_s`, peaks `peak`
    in units of the stimulated maximum.

    The default is biceps-led with some triceps co-activation (the study's volitional EMG rose in both
    muscles), so it pulls the elbow into flexion, away from an extension target."""
    x = (t - onset_s) / duration_s
    pulse = jnp.where((x >= 0) & (x <= 1), 0.5 * (1 - jnp.cos(2 * jnp.pi * x)), 0.0)
    return pulse * jnp.asarray(peak, jnp.float32)


class FesElbow(MjxRobot):
    name = "fes_elbow"

    def _build_xml(self, c: FesElbowConfig) -> str:
        icom = c.forearm_mass_kg * 0.3**2 / 12.0
        fmt = {
            "stiffness": c.stiffness_nm_per_rad, "rest_deg": c.rest_deg, "damping": c.damping_nms,
            "com": c.forearm_com_m, "mass": c.forearm_mass_kg, "icom": icom,
        }
        return _XML_PATH.read_text().format(**fmt)

    def __init__(self, config: FesElbowConfig | None = None):
        super().__init__(config or default_config())
        c = self.config
        self._sign = jnp.array([-1.0, 1.0])  # biceps flexes, triceps extends
        self._tmax = jnp.asarray(c.max_torque_nm, jnp.float32)
        self._phi_opt = jnp.deg2rad(jnp.asarray(c.optimal_angle_deg, jnp.float32))

    @property
    def action_size(self) -> int:
        return 2  # pulse widths; the MJCF has one net-torque motor

    def muscle_torque(self, phi, activation, fitness) -> jax.Array:
        """Net muscle torque (N·m, scalar) at angle φ (rad)."""
        fl = jnp.exp(-(((phi - self._phi_opt) / self.config.torque_angle_width_rad) ** 2))
        return jnp.sum(self._sign * self._tmax * activation * fitness * fl)

    def _obs(self, data: mjx.Data, info) -> jax.Array:
        return jnp.concatenate(
            [
                self.sensor(data, "angle"),
                self.sensor(data, "angular_velocity"),
                data.qacc,
                info["activation"],
                info["fitness"],
            ]
        ).astype(jnp.float32)

    def reset_with(self, model: mjx.Model, rng: jax.Array, phi0_rad=None) -> State:
        """Relaxed arm at `init_angle_deg` (or `phi0_rad`), fresh muscles; `rng` is unused."""
        del rng
        phi0 = np.deg2rad(self.config.init_angle_deg) if phi0_rad is None else phi0_rad
        data = self.make_data(model, jnp.array([phi0], jnp.float32))
        zero = jnp.zeros((), jnp.float32)
        info = {
            "activation": jnp.zeros(2, jnp.float32),
            "fitness": jnp.ones(2, jnp.float32),
            "disturbance": zero,
            "voluntary": jnp.zeros(2, jnp.float32),
            "target": jnp.asarray(phi0, jnp.float32),
        }
        metrics = {"reward/tracking": zero, "abs_error_deg": zero}
        return State(data, self._obs(data, info), zero, zero, metrics, info)

    def step_with(self, model: mjx.Model, state: State, action: jax.Array) -> State:
        """One control period: pulse widths (2,) µs → new state."""
        c = self.config
        pw = jnp.clip(jnp.asarray(action, jnp.float32), 0.0, c.max_pulse_width_us)
        r = recruitment(pw, jnp.asarray(c.recruit_mid_us), jnp.asarray(c.recruit_width_us), c.max_pulse_width_us)
        r = r + state.info["voluntary"]
        a_prev, f_prev = state.info["activation"], state.info["fitness"]
        a = a_prev + (1.0 - np.exp(-c.ctrl_dt / c.activation_tau_s)) * (r - a_prev)
        dfit = -a * f_prev / c.fatigue_tau_s + (1.0 - f_prev) * (1.0 - a) / c.recovery_tau_s
        f = jnp.clip(f_prev + c.ctrl_dt * dfit, c.min_fitness, 1.0)
        dist = state.info["disturbance"]

        def ctrl_fn(d):
            tau = self.muscle_torque(d.qpos[0], a, f) + dist
            return jnp.reshape(tau, (1,)), d.qfrc_applied

        data = self.substep(model, state.data, ctrl_fn)
        info = {**state.info, "activation": a, "fitness": f}
        err = info["target"] - data.qpos[0]
        tracking = -(err**2)
        metrics = {"reward/tracking": tracking, "abs_error_deg": jnp.rad2deg(jnp.abs(err))}
        return state.replace(
            data=data, obs=self._obs(data, info), reward=tracking,
            done=self.done_if_diverged(data), metrics=metrics, info=info,
        )


def with_disturbance(state: State, tau) -> State:
    """Set the volitional (spasm) torque (N·m) applied during the next step."""
    return state.replace(info={**state.info, "disturbance": jnp.asarray(tau, jnp.float32)})


def with_voluntary(state: State, drive) -> State:
    """Set the volitional drive (2,) ≥ 0 [biceps, triceps] (units of the stimulated maximum) for the next step."""
    return state.replace(info={**state.info, "voluntary": jnp.asarray(drive, jnp.float32)})


def with_target(state: State, phi_target_rad) -> State:
    """Set the target angle (rad) the reward and metrics refer to."""
    return state.replace(info={**state.info, "target": jnp.asarray(phi_target_rad, jnp.float32)})
