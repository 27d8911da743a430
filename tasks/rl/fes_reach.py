"""FES elbow reaching (the FES study): stimulate biceps/triceps to bring the elbow from 120° to a target angle.

Observation (4,): φ (rad), φ̇ (rad/s), φ̈ (rad/s²), φ* − φ (rad). Action (2,) in [-1, 1] → pulse widths
(a + 1) / 2 · 400 µs [biceps, triceps]. Reward −(φ* − φ)² (rad²); γ = 0.99 in the study; 60-step episodes
(3 s at 50 ms). The arm is either the MJX `fes_elbow` model (the "real" arm, `arm_model=None`) or a fitted
`ArmModel` (`tasks.rl.fes_arm_model`), the study's training surrogate. Targets are drawn uniformly from
`targets_deg` at reset.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_models.fes_elbow import FesElbow, spasm_torque, with_disturbance
from tasks.rl.base import Env, State, count_step, episode_info
from tasks.rl.fes_arm_model import ArmModel, next_history

TRAIN_TARGETS_DEG = (130.0, 145.0, 160.0)
TEST_TARGETS_DEG = (130.0, 140.0, 150.0, 160.0)


class FesReach(Env):
    discrete = False

    def __init__(self, arm_model: ArmModel | None = None, targets_deg=TRAIN_TARGETS_DEG, episode_steps: int = 60,
                 init_noise_deg: float = 0.0, robot: FesElbow | None = None):
        self.robot = robot or FesElbow()
        self.arm_model = arm_model
        self.targets = jnp.deg2rad(jnp.asarray(targets_deg, jnp.float32))
        self.episode_steps = episode_steps
        self.init_noise = float(np.deg2rad(init_noise_deg))
        self.max_us = float(self.robot.config.max_pulse_width_us)
        self.limits = jnp.asarray(self.robot.mj_model.jnt_range[0], jnp.float32)  # (2,) rad

    def _obs(self, kin, target):
        return jnp.concatenate([kin, (target - kin[0])[None]]).astype(jnp.float32)

    def reset(self, rng: jax.Array) -> State:
        k_target, k_noise = jax.random.split(rng)
        target = jax.random.choice(k_target, self.targets)
        phi0 = np.deg2rad(self.robot.config.init_angle_deg) + self.init_noise * jax.random.uniform(
            k_noise, minval=-1.0, maxval=1.0)
        if self.arm_model is None:
            rs = self.robot.reset_with(self.robot.mjx_model, rng, phi0_rad=phi0)
            kin, pipeline = rs.obs[:3], rs
        else:
            kin = jnp.stack([phi0, 0.0, 0.0]).astype(jnp.float32)
            pipeline = kin
        zero = jnp.zeros((), jnp.float32)
        info = {**episode_info(), "target": target, "h": jnp.zeros(2), "t": zero}
        return State(pipeline, self._obs(kin, target), zero, zero, {"abs_error_deg": zero}, info)

    def step(self, state: State, action: jax.Array) -> State:
        pw = (jnp.clip(action, -1.0, 1.0) + 1.0) * 0.5 * self.max_us
        info = state.info
        if self.arm_model is None:
            rs = self.robot.step(state.pipeline_state, pw)
            kin, pipeline, diverged = rs.obs[:3], rs, rs.done
        else:
            kin = self.arm_model.step(state.pipeline_state, pw, info["h"])
            phi = jnp.clip(kin[0], self.limits[0], self.limits[1])  # the joint limits the network never saw
            kin = jnp.where(phi == kin[0], kin, jnp.stack([phi, 0.0, 0.0]))
            pipeline, diverged = kin, ~jnp.all(jnp.isfinite(kin))
        err = info["target"] - kin[0]
        info = {**info, "h": next_history(info["h"], pw, self.robot.dt), "t": info["t"] + self.robot.dt}
        info, done = count_step(info, diverged, self.episode_steps)
        metrics = {**state.metrics, "abs_error_deg": jnp.rad2deg(jnp.abs(err))}
        return State(pipeline, self._obs(kin, info["target"]), -(err**2), done, metrics, info)

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "mjx" if self.arm_model is None else "arm_model"


def rollout(env: FesReach, policy, key: jax.Array, target_deg, steps: int, spasm_onset_s: float | None = None,
            spasm_nm: float = -3.0):
    """Deterministic-policy rollout on `env` to `target_deg`: angles (steps + 1,) deg, velocities (steps + 1,) deg/s.

    With `spasm_onset_s`, a volitional contraction (`spasm_torque`, `spasm_nm` peak) acts from that time on
    (real arm only).
    """
    s = env.reset(key)
    s = s.replace(info={**s.info, "target": jnp.deg2rad(jnp.asarray(target_deg, jnp.float32))})
    s = s.replace(obs=env._obs(s.obs[:3], s.info["target"]))

    def body(s, _):
        if spasm_onset_s is not None:
            s = s.replace(pipeline_state=with_disturbance(s.pipeline_state,
                                                          spasm_torque(s.info["t"], spasm_onset_s,
                                                                       amplitude_nm=spasm_nm)))
        s = env.step(s, policy(s.obs))
        return s, s.obs[:2]

    s0 = s.obs[:2]
    _, kin = jax.lax.scan(body, s, None, length=steps)
    kin = jnp.concatenate([s0[None], kin])
    return jnp.rad2deg(kin[:, 0]), jnp.rad2deg(kin[:, 1])


def table1_metrics(angles_deg: np.ndarray, vel_deg_s: np.ndarray, target_deg: float, dt: float,
                   band_deg: float = 2.0, final_s: float = 0.5) -> dict[str, float]:
    """The study's Table 1 metrics of one reach: absolute error over the last `final_s` (deg), settling time
    (s; first time after which |error| stays within `band_deg`, nan if never), smoothness mean|v| / max|v|."""
    err = np.abs(np.asarray(angles_deg) - target_deg)
    n_final = max(1, int(round(final_s / dt)))
    outside = np.nonzero(err > band_deg)[0]
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == err.size - 1:
        settle = float("nan")
    else:
        settle = float((outside[-1] + 1) * dt)
    v = np.abs(np.asarray(vel_deg_s))
    return {"abs_error_deg": float(err[-n_final:].mean()), "settling_s": settle,
            "smoothness": float(v.mean() / max(v.max(), 1e-9))}
