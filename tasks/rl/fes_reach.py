"""FES elbow reaching (the FES study): stimulate biceps/triceps to bring the elbow from 120° to a target angle.

Observation (4,): φ (rad), φ̇ (rad/s), φ̈ (rad/s²), φ* − φ (rad). Action (2,) in [-1, 1] → pulse widths
(a + 1) / 2 · 400 µs [biceps, triceps]. Reward −(φ* − φ)² (rad²); γ = 0.99 in the study; 60-step episodes
(3 s at 50 ms). The arm is either the MJX `fes_elbow` model (the "real" arm, `arm_model=None`) or a fitted
`ArmModel` (`tasks.rl.fes_arm_model`), the study's training surrogate. Targets are drawn uniformly from
`targets_deg` at reset. `evaluate_study` is the study's test: Table 1 (`table1_metrics`, 10 repetitions per
target) and the spasm experiment.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_models.fes_elbow import FesElbow, spasm_torque, voluntary_drive, with_disturbance, with_voluntary
from tasks.rl.base import Env, State, count_step, episode_info
from tasks.rl.fes_arm_model import ArmModel, next_history

TRAIN_TARGETS_DEG = (130.0, 145.0, 160.0)
TEST_TARGETS_DEG = (130.0, 140.0, 150.0, 160.0)
# The study defines t_set as "the time needed to reach the target and stop the arm in that position" and gives no
# band; ours is 1°, just above its largest mean absolute error (0.67°) and its "absolute position error <0.7°".
SETTLING_BAND_DEG = 1.0
SPASM_ONSET_S = 1.7  # "After 1.7s, the subject made a quick muscle contraction"
SPASM_CHECK_S = 2.0  # "We checked the elbow angle after 2s from the disturbance occurrence"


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
            spasm: str = "voluntary", spasm_drive=(2.5, 0.5), spasm_nm: float = -3.0) -> dict[str, jax.Array]:
    """Deterministic-policy rollout on `env` to `target_deg`.

    Returns angle_deg (steps + 1,), velocity_deg_s (steps + 1,), pulse_width_us (steps, 2) [biceps, triceps]
    applied during each step, voluntary (steps, 2) the subject's drive during each step. With `spasm_onset_s`
    (real arm only) the subject contracts from that time on: `spasm="voluntary"`, a volitional drive
    (`voluntary_drive`, `spasm_drive` peaks) of both muscles; `spasm="torque"`, a scripted joint torque
    (`spasm_torque`, `spasm_nm` peak).
    """
    if spasm not in ("voluntary", "torque"):
        raise ValueError(f"spasm must be 'voluntary' or 'torque', got {spasm!r}")
    s = env.reset(key)
    s = s.replace(info={**s.info, "target": jnp.deg2rad(jnp.asarray(target_deg, jnp.float32))})
    s = s.replace(obs=env._obs(s.obs[:3], s.info["target"]))

    def body(s, _):
        drive = jnp.zeros(2, jnp.float32)
        if spasm_onset_s is not None:
            t, ps = s.info["t"], s.pipeline_state
            if spasm == "voluntary":
                drive = voluntary_drive(t, spasm_onset_s, peak=spasm_drive)
                ps = with_voluntary(ps, drive)
            else:
                ps = with_disturbance(ps, spasm_torque(t, spasm_onset_s, amplitude_nm=spasm_nm))
            s = s.replace(pipeline_state=ps)
        action = policy(s.obs)
        s = env.step(s, action)
        pw = (jnp.clip(action, -1.0, 1.0) + 1.0) * 0.5 * env.max_us
        return s, (s.obs[:2], pw, drive)

    s0 = s.obs[:2]
    _, (kin, pw, drive) = jax.lax.scan(body, s, None, length=steps)
    kin = jnp.rad2deg(jnp.concatenate([s0[None], kin]))
    return {"angle_deg": kin[:, 0], "velocity_deg_s": kin[:, 1], "pulse_width_us": pw, "voluntary": drive}


def table1_metrics(angles_deg: np.ndarray, vel_deg_s: np.ndarray, target_deg: float, dt: float,
                   band_deg: float = SETTLING_BAND_DEG, pw_us: np.ndarray | None = None) -> dict[str, float]:
    """The study's Table 1 measures of one repetition, samples i = 0..T at times i·dt.

    angles_deg, vel_deg_s (T + 1,); pw_us (T, 2) optional, the pulse widths applied during each step.
    settling_s: t_set, the first time from which |φ − φ*| stays within `band_deg` to the end (nan if the last
    sample is outside); abs_error_deg: e_abs, the final |φ − φ*|; smoothness: sm = mean|φ̇| / max|φ̇| over
    [0, t_set] (nan if never settled); with pw_us, hold_biceps_us / hold_triceps_us: the mean pulse widths from
    t_set to the end (nan if never settled), the co-contraction the study saw while holding.
    """
    ang, v = np.asarray(angles_deg, float), np.abs(np.asarray(vel_deg_s, float))
    err = np.abs(ang - target_deg)
    outside = np.nonzero(err > band_deg)[0]
    i_set = 0 if outside.size == 0 else int(outside[-1]) + 1
    settled = i_set < err.size
    m = {"abs_error_deg": float(err[-1]), "settling_s": float(i_set * dt) if settled else float("nan"),
         "smoothness": float(v[:i_set + 1].mean() / max(v[:i_set + 1].max(), 1e-9)) if settled else float("nan")}
    if pw_us is not None:
        hold = np.asarray(pw_us, float)[i_set:] if settled else np.zeros((0, 2))
        mean = hold.mean(0) if hold.shape[0] else np.full(2, np.nan)
        m |= {"hold_biceps_us": float(mean[0]), "hold_triceps_us": float(mean[1])}
    return m


def _stats(values) -> dict:
    """mean and SD over the finite values (None if none is), and how many were finite."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return {"mean": float(v.mean()) if v.size else None, "sd": float(v.std()) if v.size else None,
            "n_valid": int(v.size)}


# decimals kept of the stored traces (0.001°, 0.001°/s, 0.1 µs); the measures are computed on the rounded traces
ROUND = {"angle_deg": 3, "velocity_deg_s": 3, "pulse_width_us": 1, "voluntary": 4}


def evaluate_study(env: FesReach, policy, key: jax.Array, targets_deg=TEST_TARGETS_DEG, repetitions: int = 10,
                   steps: int = 60, spasm: str = "voluntary", spasm_target_deg: float = 140.0) -> dict:
    """The study's test of `policy(obs) -> action` on `env` (the real arm: start jitter `env.init_noise`).

    Returns (JSON-able) table1: per target {measure: mean, sd, n_valid} over `repetitions`; repetitions: per
    target the `table1_metrics` of each; trajectories: per target angle_deg (R, steps + 1), velocity_deg_s
    (R, steps + 1), pulse_width_us (R, steps, 2); spasm: the contraction at `SPASM_ONSET_S` while reaching
    `spasm_target_deg`, the angle `SPASM_CHECK_S` later, and its traces.
    """
    dt = env.robot.dt
    reach = jax.jit(jax.vmap(lambda k, tg: rollout(env, policy, k, tg, steps), in_axes=(0, None)))
    table, reps, trajs = {}, {}, {}
    for tg in targets_deg:
        tr = {k: np.round(np.asarray(v), ROUND[k]) for k, v in
              reach(jax.random.split(jax.random.fold_in(key, int(tg)), repetitions), tg).items()}
        rows = [table1_metrics(a, v, tg, dt, pw_us=p)
                for a, v, p in zip(tr["angle_deg"], tr["velocity_deg_s"], tr["pulse_width_us"], strict=True)]
        name = f"{tg:.0f}"
        table[name] = {k: _stats([r[k] for r in rows]) for k in rows[0]}
        reps[name] = rows
        trajs[name] = {k: tr[k].tolist() for k in ("angle_deg", "velocity_deg_s", "pulse_width_us")}
    n = int(round((SPASM_ONSET_S + SPASM_CHECK_S) / dt))
    sp = {k: np.round(np.asarray(v), ROUND[k]) for k, v in jax.jit(
        lambda k: rollout(env, policy, k, spasm_target_deg, n, spasm_onset_s=SPASM_ONSET_S, spasm=spasm))(key).items()}
    ang, i_on = sp["angle_deg"], int(round(SPASM_ONSET_S / dt))
    spasm_out = {"kind": spasm, "target_deg": spasm_target_deg, "onset_s": SPASM_ONSET_S, "check_s": SPASM_CHECK_S,
                 "angle_before_deg": float(ang[i_on]), "angle_2s_after_deg": float(ang[-1]),
                 "final_abs_error_deg": float(abs(ang[-1] - spasm_target_deg)),
                 "peak_deviation_deg": float(np.max(np.abs(ang[i_on:] - spasm_target_deg))),
                 **{k: sp[k].tolist() for k in ("angle_deg", "pulse_width_us", "voluntary")}}
    return {"table1": table, "repetitions": reps, "trajectories": trajs, "spasm": spasm_out, "dt": dt,
            "settling_band_deg": SETTLING_BAND_DEG}
