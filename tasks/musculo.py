"""Muscle excitations and EMG for a movement, from the reduced MyoSuite/MoBL arm (`mjx_models.myoarm`).

Pipeline for one repetition (native MuJoCo, one CPU thread):

1. Kinematics: a joint-angle trajectory in exo3's coordinates (T, 3) at the model's 500 Hz, mapped to
   the model's shoulder coordinates (`myoarm.exo3_to_model`); velocities and accelerations by finite
   differences.
2. Inverse dynamics: `mujoco.mj_inverse` on all 14 joints with constraints disabled, projected onto the 3
   independent coordinates, τ = Gᵀ·qfrc_inverse (the girdle joints follow the elevation linearly).
3. Static optimisation (Crowninshield & Brand 1981): per step, minimise Σ aᵢ² subject to
   Gᵀ·Rᵀ·(gain(l, v)·a + bias(l, v)) = τ and 0 ≤ a ≤ 1, with R the muscles' moment arms and gain/bias
   MuJoCo's muscle force-length-velocity curves at the step's muscle lengths and velocities (muscle force is
   linear in activation, so this is a bounded least-squares problem). The equality is enforced by a
   penalty (weight `penalty`), solved by `scipy.optimize.lsq_linear` (BVLS); what the muscles cannot
   supply is returned as the residual torque.
4. Activation dynamics: MuJoCo's muscle model, da/dt = (u − a)/τ(u, a), τ = τ_act·(0.5 + 1.5a) when
   u > a, τ_deact/(0.5 + 1.5a) otherwise (Millard et al. 2013, J Biomech Eng 135:021005; τ_act = 10 ms,
   τ_deact = 40 ms are MuJoCo's defaults and myo-sim's values for every kept muscle). It is inverted
   exactly for the discrete Euler update, so the excitation u that yields the optimised activation is
   known in closed form (clipped to [0, 1]).
5. Forward check: the model is driven with those excitations in `mujoco.mj_step`. Open loop
   (`mode="open_loop"`) the excitations come from the reference trajectory alone and the simulated arm
   drifts (measured, reported). With `mode="feedback"` (computed muscle control in the sense of Thelen,
   Anderson & Delp 2003, J Biomech 36:321, with a one-step look-ahead) steps 2–4 run on the simulated
   state with a PD-corrected desired acceleration, and the excitations are those that actually produce
   the simulated movement (replaying them open loop reproduces it to 1e-9 rad).
6. Electromechanical delay: the electrodes see the neural excitation `emd_s` before the muscle model
   receives it (a pure delay, as in EMG-driven models, Lloyd & Besier 2003, J Biomech 36:765, fitted
   10–100 ms; EMG-to-force delays of ≈40–55 ms for the elbow flexors, Cavanagh & Komi 1979, Eur J Appl
   Physiol 42:159). The activation dynamics add their own lag on top.
7. EMG: the 9 electrode channels pool model muscles (`myoarm.ELECTRODES`) and go through the existing
   generator's electrode placement, crosstalk and session shift (`tasks.myo.electrodes`) and its
   band-limited carrier (`tasks.myo.carrier_bands`), with fatigue, mains and sensor noise as there.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import os

import joblib
import mujoco
import numpy as np
import scipy.optimize
import scipy.signal

from mjx_models import myoarm
from tasks import myo
from tasks import signals as S


@dataclasses.dataclass(frozen=True)
class MusculoParams:
    emd_s: float = 0.03  # excitation (EMG) → muscle-model input pure delay (Lloyd & Besier 2003: 10–100 ms)
    tau_act_s: float = 0.01  # activation time constant (MuJoCo default, Millard et al. 2013)
    tau_deact_s: float = 0.04  # deactivation time constant (same source)
    kp: float = 400.0  # feedback mode: desired-acceleration gains, 1/s² and 1/s (20 rad/s, critically damped)
    kd: float = 40.0
    penalty: float = 100.0  # weight on the torque equality, per N·m
    min_excitation: float = 0.0
    settle_s: float = 0.1  # held at the first pose before the movement and dropped (the soft girdle
    # equality constraints settle in the first ~20 ms), so outputs start from a steady posture


def default_params() -> MusculoParams:
    return MusculoParams()


@dataclasses.dataclass
class Result:
    """One movement. Arrays at the model rate (T = number of steps).

    q_ref, q_sim: (T, 3) exo3 coordinates (rad); excitation: (T, n_muscles) what the electrodes see
    (leads the muscle input by emd_s); u: (T, n_muscles) muscle-model input; activation: (T, n_muscles);
    tau_required: (T, 3) inverse-dynamics torque on the model's coordinates; residual: (T, 3) what the
    muscles could not supply; muscle_torque: (T, 3) Gᵀ·Rᵀ·F of the simulated muscles.
    """

    q_ref: np.ndarray
    q_sim: np.ndarray
    excitation: np.ndarray
    u: np.ndarray
    activation: np.ndarray
    tau_required: np.ndarray
    residual: np.ndarray
    muscle_torque: np.ndarray
    dt: float
    state0: tuple[np.ndarray, np.ndarray, np.ndarray]  # full qpos, qvel, act at the first output sample

    @property
    def tracking_rmse_deg(self) -> np.ndarray:
        """(3,) RMS error per exo3 joint, degrees."""
        return np.rad2deg(np.sqrt(np.mean((self.q_sim - self.q_ref) ** 2, axis=0)))

    @property
    def tracking_max_deg(self) -> np.ndarray:
        return np.rad2deg(np.max(np.abs(self.q_sim - self.q_ref), axis=0))


def derivatives(q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration (T, n) by central differences (one-sided at the ends)."""
    qd = np.gradient(q, dt, axis=0)
    return qd, np.gradient(qd, dt, axis=0)


def _dense_moment(m, d) -> np.ndarray:
    R = np.zeros((m.nu, m.nv))
    mujoco.mju_sparse2dense(R, d.actuator_moment, d.moment_rownnz, d.moment_rowadr, d.moment_colind)
    return R


def _muscle_terms(arm: myoarm.MyoArm, d, m=None) -> tuple[np.ndarray, np.ndarray]:
    """(A, c) with reduced muscle torque = A @ a + c at d's positions and velocities: A (3, nu), c (3,).
    `m`: a model of the same structure as arm's (e.g. `user_model`'s), default arm.mj_model."""
    m = arm.mj_model if m is None else m
    mujoco.mj_fwdPosition(m, d)
    mujoco.mj_fwdVelocity(m, d)
    act = d.act.copy()
    d.act[:] = 0.0
    mujoco.mj_fwdActuation(m, d)
    bias = d.actuator_force.copy()
    d.act[:] = 1.0
    mujoco.mj_fwdActuation(m, d)
    gain = d.actuator_force - bias
    d.act[:] = act
    RG = _dense_moment(m, d) @ arm.G  # (nu, 3)
    return (RG * gain[:, None]).T, RG.T @ bias


def inverse_dynamics(arm: myoarm.MyoArm, d, q, qd, qdd, m=None) -> np.ndarray:
    """Torque (3,) on the independent coordinates that realises (q, qd, qdd) of the model coordinates.
    `m` as in `_muscle_terms`."""
    m = arm.mj_model if m is None else m
    d.qpos[:] = arm.G @ q
    d.qvel[:] = arm.G @ qd
    d.qacc[:] = arm.G @ qdd
    flags = m.opt.disableflags
    m.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    try:
        mujoco.mj_inverse(m, d)
    finally:
        m.opt.disableflags = flags
    return arm.G.T @ d.qfrc_inverse


def static_optimisation(A: np.ndarray, b: np.ndarray, penalty: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """min Σ a² + penalty²·|A a − b|² over 0 ≤ a ≤ 1. Returns (a (nu,), residual b − A a (3,))."""
    nu = A.shape[1]
    M = np.vstack([penalty * A, np.eye(nu)])
    y = np.concatenate([penalty * b, np.zeros(nu)])
    a = scipy.optimize.lsq_linear(M, y, bounds=(0.0, 1.0), method="bvls").x
    return a, b - A @ a


def invert_activation(a_now: np.ndarray, a_next: np.ndarray, dt: float, p: MusculoParams) -> np.ndarray:
    """Muscle input u that takes activation a_now to a_next in one Euler step of MuJoCo's muscle dynamics."""
    a_now = np.clip(a_now, 0.0, 1.0)
    rising = a_next > a_now
    tau = np.where(rising, p.tau_act_s * (0.5 + 1.5 * a_now), p.tau_deact_s / (0.5 + 1.5 * a_now))
    return np.clip(a_now + tau * (a_next - a_now) / dt, p.min_excitation, 1.0)


def _set_dynamics(arm: myoarm.MyoArm, p: MusculoParams) -> None:
    arm.mj_model.actuator_dynprm[:, 0] = p.tau_act_s
    arm.mj_model.actuator_dynprm[:, 1] = p.tau_deact_s


def simulate(arm: myoarm.MyoArm, q_exo: np.ndarray, params: MusculoParams | None = None,
             mode: str = "feedback") -> Result:
    """Excitations that make the arm perform q_exo (T, 3) (exo3 coordinates, rad, at the model's timestep),
    and the forward simulation driven by them. See the module docstring for the two modes."""
    if mode not in ("feedback", "open_loop"):
        raise ValueError(f"mode must be 'feedback' or 'open_loop', got {mode!r}")
    p = params or default_params()
    _set_dynamics(arm, p)
    m = arm.mj_model
    dt = m.opt.timestep
    q_exo = np.asarray(q_exo, np.float64)
    n0 = int(round(p.settle_s / dt))
    qr = myoarm.exo3_to_model(np.concatenate([np.repeat(q_exo[:1], n0, axis=0), q_exo]))
    qrd, qrdd = derivatives(qr, dt)
    T, nu = len(qr), m.nu
    work = mujoco.MjData(m)
    d = mujoco.MjData(m)
    u = np.zeros((T, nu))
    act = np.zeros((T, nu))
    tau = np.zeros((T, 3))
    res = np.zeros((T, 3))
    mus = np.zeros((T, 3))
    q_sim = np.zeros((T, 3))

    def solve(q, qd, qdd, a_state):
        t_req = inverse_dynamics(arm, work, q, qd, qdd)
        work.act[:] = a_state
        A, c = _muscle_terms(arm, work)
        a, r = static_optimisation(A, t_req - c, p.penalty)
        return a, r, t_req

    d.qpos[:] = arm.G @ qr[0]
    d.qvel[:] = arm.G @ qrd[0]
    a0, _, _ = solve(qr[0], qrd[0], qrdd[0], np.zeros(nu))
    if mode == "open_loop":
        a_star = np.zeros((T, nu))
        for t in range(T):
            a_star[t], res[t], tau[t] = solve(qr[t], qrd[t], qrdd[t], a_star[t - 1] if t else a0)
        a0 = a_star[0]
    d.act[:] = a0
    ind = arm.independent_dofs
    state0 = None
    for t in range(T):
        if t == n0:
            state0 = (d.qpos.copy(), d.qvel.copy(), d.act.copy())
        q_now, qd_now = d.qpos[ind].copy(), d.qvel[ind].copy()
        q_sim[t] = q_now
        act[t] = d.act
        nxt = min(t + 1, T - 1)
        if mode == "feedback":
            qdd_des = qrdd[nxt] + p.kp * (qr[nxt] - q_now) + p.kd * (qrd[nxt] - qd_now)
            a_next, res[t], tau[t] = solve(q_now, qd_now, qdd_des, d.act)
        else:
            a_next = a_star[nxt]
        u[t] = invert_activation(d.act, a_next, dt, p)
        d.ctrl[:] = u[t]
        mujoco.mj_forward(m, d)
        mus[t] = arm.G.T @ (_dense_moment(m, d).T @ d.actuator_force)
        mujoco.mj_step(m, d)
    k = int(round(p.emd_s / dt))
    u, act, tau, res, mus, q_sim = (x[n0:] for x in (u, act, tau, res, mus, q_sim))
    excitation = np.concatenate([u[k:], np.repeat(u[-1:], k, axis=0)]) if k else u.copy()
    return Result(q_ref=q_exo, q_sim=myoarm.model_to_exo3(q_sim), excitation=excitation, u=u, activation=act,
                  tau_required=tau, residual=res, muscle_torque=mus, dt=dt, state0=state0)


def replay(arm: myoarm.MyoArm, result: Result, params: MusculoParams | None = None) -> np.ndarray:
    """Drive the arm open loop with result.u from result's initial state; returns q (T, 3) exo3 coordinates."""
    p = params or default_params()
    _set_dynamics(arm, p)
    m = arm.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.act[:] = result.state0
    out = np.zeros((len(result.u), 3))
    for t in range(len(result.u)):
        out[t] = d.qpos[arm.independent_dofs]
        d.ctrl[:] = result.u[t]
        mujoco.mj_step(m, d)
    return myoarm.model_to_exo3(out)


# -- movements -------------------------------------------------------------------------------------------

def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def reach(dt: float, q0_deg, goal_deg, rest_s: float = 0.3, move_s: float = 0.8, hold_s: float = 0.3,
          back: bool = True) -> np.ndarray:
    """One minimum-jerk reach from q0 to q0 + goal (exo3 coordinates, degrees) and back: (T, 3) rad."""
    total = rest_s + move_s + hold_s + (move_s + rest_s if back else 0.0)
    t = np.arange(int(round(total / dt))) * dt
    s = min_jerk((t - rest_s) / move_s)
    if back:
        s = s - min_jerk((t - rest_s - move_s - hold_s) / move_s)
    return np.deg2rad(np.asarray(q0_deg, float) + s[:, None] * np.asarray(goal_deg, float))


def repetition(rng: np.random.Generator, dt: float, duration_s: float = 20.0, joints=(0, 1, 2),
               q0_deg=(10.0, 10.0, 15.0), amplitude_deg=(60.0, 50.0, 80.0), move_s=(0.9, 1.6),
               pause_s=(0.5, 2.0), hold_s: float = 0.4) -> np.ndarray:
    """About `duration_s` of reach-hold-return cycles at a drawn pace (exo3 coordinates, (T, 3) rad)."""
    n = int(round(duration_s / dt))
    t = np.arange(n) * dt
    pace = rng.uniform(*move_s)
    mask = np.zeros(3)
    mask[list(joints)] = 1.0
    q = np.zeros((n, 3))
    start = rng.uniform(*pause_s) / 2
    while start + 2 * pace + hold_s < duration_s:
        goal = mask * np.asarray(amplitude_deg) * rng.uniform(0.8, 1.05)
        s = min_jerk((t - start) / pace) - min_jerk((t - start - pace - hold_s) / pace)
        q += s[:, None] * goal
        start += 2 * pace + hold_s + rng.uniform(*pause_s)
    return np.deg2rad(np.asarray(q0_deg) + q)


# -- onsets and EMG --------------------------------------------------------------------------------------

def onset(x: np.ndarray, dt: float, frac: float = 0.05) -> float:
    """Time (s) at which x (T,) or (T, n) first departs from its initial value by `frac` of its largest
    departure (summed over columns: a change in any channel, up or down, counts)."""
    x = np.asarray(x, float)
    dev = np.abs(x - x[0])
    dev = dev.sum(axis=1) if dev.ndim == 2 else dev
    return int(np.argmax(dev >= frac * dev.max())) * dt


def onsets(result: Result, arm: myoarm.MyoArm, joint: int = 2, frac: float = 0.05) -> dict:
    """Onset times (s), for a movement from rest, of: the 9 electrode channels' excitation ("emg", any
    channel changing, including an antagonist falling silent), the elbow flexor channels' rise ("agonist":
    biceps, brachialis, brachioradialis pooled), the muscle-model input ("input"), the muscles' torque on the
    moving coordinate ("force") and the joint's velocity ("motion"), each at `frac` of its largest change."""
    dt = result.dt
    ch = arm.channels(result.excitation)
    flex = ch[:, [arm.channel_names.index(n) for n in ("biceps_brachii", "brachialis", "brachioradialis")]]
    coord = 2 if joint == 2 else 1  # the model's elbow coordinate; exo3's shoulder joints move the elevation
    return {
        "emg": onset(ch, dt, frac),
        "agonist": onset(np.maximum(flex.sum(1) - flex[0].sum(), 0.0), dt, frac),
        "input": onset(arm.channels(result.u), dt, frac),
        "force": onset(result.muscle_torque[:, coord], dt, frac),
        "motion": onset(np.gradient(result.q_sim[:, joint], dt), dt, frac),
    }


def emg(rng: np.random.Generator, result: Result, arm: myoarm.MyoArm, traits: dict, session: int,
        cfg: myo.MyoConfig, fatigue: float = 0.0) -> np.ndarray:
    """Raw EMG (n_emg, 9) in mV at `signals.EMG_HZ` from the excitations of `result` (what the electrodes see),
    with the existing generator's carrier, fatigue, electrodes, crosstalk, mains and noise (tasks/myo.py)."""
    exc = arm.channels(result.excitation)
    n_emg = int((len(exc) - 1) * result.dt * S.EMG_HZ)
    return emg_from_channels(rng, exc, result.dt, n_emg, traits, session, cfg, fatigue)


def emg_from_channels(rng: np.random.Generator, exc: np.ndarray, dt: float, n_emg: int, traits: dict,
                      session: int, cfg: myo.MyoConfig, fatigue: float = 0.0,
                      gains: np.ndarray | None = None) -> np.ndarray:
    """Raw EMG (n_emg, 9) in mV at `signals.EMG_HZ` from the 9 electrode channels' excitation exc (T, 9) sampled
    every dt: band-limited carrier modulated by the excitation (fatigue shifts its spectrum down and its
    amplitude up), per-channel amplitude `gains` (skin and tissue; default 1), the user's electrode placement,
    crosstalk and session shift (`tasks.myo.electrodes`), 50 Hz mains and sensor noise."""
    t_sim = np.arange(len(exc)) * dt
    t_emg = np.arange(n_emg) / S.EMG_HZ
    drive = np.stack([np.interp(t_emg, t_sim, exc[:, c]) for c in range(exc.shape[1])], 1)
    if gains is not None:
        drive = drive * gains
    hi_sos, lo_sos = myo.carrier_bands()
    hi = scipy.signal.sosfilt(hi_sos, rng.normal(size=drive.shape), axis=0)
    lo = scipy.signal.sosfilt(lo_sos, rng.normal(size=drive.shape), axis=0)
    mix = 0.6 * fatigue
    source = drive * (1.0 + 0.3 * fatigue) * (np.sqrt(1 - mix) * hi / hi.std() + np.sqrt(mix) * lo / lo.std()) * 0.5
    out = myo.electrodes(source, traits, session, cfg)
    mains = cfg.mains_mv * (1 + session) * np.sin(2 * np.pi * 50.0 * t_emg + rng.uniform(0, 2 * np.pi))[:, None]
    return (out + mains + cfg.noise_mv * rng.normal(size=out.shape)).astype(np.float32)


# -- a population of users -------------------------------------------------------------------------------

def static_optimisation_batch(A: np.ndarray, b: np.ndarray, lo: float = 0.0, penalty: float = 100.0,
                              iters: int = 60, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """`static_optimisation` for many steps at once: A (T, 3, nu), b (T, 3) → a (T, nu), residual (T, 3).

    Solves min ½Σa² + ½·penalty²·|A a − b|² over lo ≤ a ≤ 1 (the same problem; with lo = 0, the same
    solution) through its dual: a = clip(Aᵀλ, lo, 1), residual = λ/penalty², and λ (T, 3) maximises the
    concave g(λ) = λᵀb − |λ|²/(2·penalty²) − Σᵢ max_{aᵢ∈[lo,1]}(zᵢaᵢ − aᵢ²/2), z = Aᵀλ. Semismooth Newton
    (Hessian −(I/penalty² + A·D·Aᵀ), D the muscles inside their bounds) with a backtracking line
    search, vectorised over T."""
    A, b = np.asarray(A, np.float64), np.asarray(b, np.float64)
    T, k, _ = A.shape
    inv_p2 = 1.0 / penalty**2
    lam = np.zeros((T, k))

    def dual(lam, A, b):
        z = np.einsum("tkn,tk->tn", A, lam)
        a = np.clip(z, lo, 1.0)
        g = np.einsum("tk,tk->t", lam, b) - 0.5 * inv_p2 * np.sum(lam**2, 1) - np.sum(z * a - 0.5 * a**2, 1)
        return g, z, a

    g, z, a = dual(lam, A, b)
    eye = np.eye(k) * inv_p2
    for _ in range(iters):
        grad = b - inv_p2 * lam - np.einsum("tkn,tn->tk", A, a)
        todo = np.flatnonzero(np.max(np.abs(grad), 1) >= tol)
        if not len(todo):
            break
        inside = ((z[todo] >= lo) & (z[todo] < 1.0)).astype(np.float64)  # at a kink, take the inside branch
        H = eye + np.einsum("tkn,tn,tjn->tkj", A[todo], inside, A[todo])
        delta = np.linalg.solve(H, grad[todo, ..., None])[..., 0]
        slope = np.einsum("tk,tk->t", grad[todo], delta)  # > 0: an ascent direction
        step = np.ones(len(todo))
        for _ in range(40):  # Armijo backtracking, only on the rows not yet accepted
            trial = lam[todo] + step[:, None] * delta
            gt, zt, at = dual(trial, A[todo], b[todo])
            ok = gt >= g[todo] + 1e-4 * step * slope
            rows = todo[ok]
            lam[rows], g[rows], z[rows], a[rows] = trial[ok], gt[ok], zt[ok], at[ok]
            todo, delta, slope, step = todo[~ok], delta[~ok], slope[~ok], 0.5 * step[~ok]
            if not len(todo):
                break
    return a, inv_p2 * lam


@dataclasses.dataclass(frozen=True)
class UserMuscles:
    """One simulated user's musculoskeletal parameters (drawn by `user_muscles`)."""

    mass_scale: float  # segment masses × this (body mass / the model's 75 kg)
    inertia_scale: float  # segment inertias × this (mass scale × (height / 175 cm)²)
    strength: float  # every muscle's maximal isometric force × this
    tau_act_s: float
    tau_deact_s: float
    delay_s: float  # excitation (EMG) → muscle-model input pure delay
    floor: float  # co-contraction: the smallest activation of every muscle

    def params(self) -> MusculoParams:
        return MusculoParams(emd_s=self.delay_s, tau_act_s=self.tau_act_s, tau_deact_s=self.tau_deact_s,
                             min_excitation=self.floor)


MODEL_MASS_KG = 75.0  # the body mass MoBL's segments are taken to represent (a 50th-percentile adult male)
MODEL_HEIGHT_CM = 175.0
ACTIVATION_LAG_S = 0.02  # ≈ what the activation dynamics add to the pure delay (measured: 18 ms, docs)


def user_muscles(user: dict, traits: dict) -> UserMuscles:
    """A user's musculoskeletal parameters, from their anthropometrics and own seed (`tasks.myo.sample_users`,
    `tasks.myo.user_traits`). Sources and assumptions: docs/s1_musculoskeletal.md."""
    rng = np.random.default_rng([user["seed"], 17])
    mass = user["mass_kg"] / MODEL_MASS_KG
    return UserMuscles(
        mass_scale=mass,
        inertia_scale=mass * (user["height_cm"] / MODEL_HEIGHT_CM) ** 2,
        strength=mass ** (2 / 3) * float(np.exp(rng.normal(0.0, 0.25))),  # force ∝ PCSA ∝ mass^(2/3)
        tau_act_s=float(rng.uniform(0.010, 0.020)),
        tau_deact_s=float(rng.uniform(0.030, 0.060)),
        delay_s=max(0.005, traits["emd"] - ACTIVATION_LAG_S),  # so that EMG → force ≈ the user's EMD
        floor=0.5 * traits["cocontraction"],
    )


_ARM_BODIES_FROM = "clavicle_r"  # this body and every body after it in the tree is the arm's
LOAD_BODY = "thirdmc_r"  # a load in the hand sits at the third metacarpal's centre of mass


def user_model(arm: myoarm.MyoArm, um: UserMuscles, load_kg: float = 0.0):
    """A copy of arm's MjModel for one user (masses, inertias, muscle strength and activation time constants
    scaled; `load_kg` added at the hand), with constraints disabled (it is used for inverse dynamics only)."""
    import copy

    m = copy.deepcopy(arm.mj_model)
    first = m.body(_ARM_BODIES_FROM).id
    m.body_mass[first:] *= um.mass_scale
    m.body_inertia[first:] *= um.inertia_scale
    if load_kg:
        m.body_mass[m.body(LOAD_BODY).id] += load_kg
    muscle = m.actuator_gaintype == int(mujoco.mjtGain.mjGAIN_MUSCLE)
    m.actuator_gainprm[muscle, 2] *= um.strength
    m.actuator_biasprm[muscle, 2] *= um.strength
    m.actuator_gainprm[~muscle, 0] *= um.strength
    m.actuator_dynprm[:, 0] = um.tau_act_s
    m.actuator_dynprm[:, 1] = um.tau_deact_s
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    return m


THELEN_STRAIN = 0.6  # passive fibre strain at the maximal isometric force (Thelen 2003, young adults)
THELEN_SHAPE = 4.0  # exponential shape factor k_PE of the passive force-length curve (same source)


def fibre_length(m, d) -> np.ndarray:
    """Normalised fibre length (n,) of `m`'s muscle actuators at d's positions, as MuJoCo's muscle computes it
    (the actuator length mapped from its lengthrange onto gainprm's operating range)."""
    i = muscle_ids(m)
    lo, hi = m.actuator_gainprm[i, 0], m.actuator_gainprm[i, 1]
    lr = m.actuator_lengthrange[i]
    return lo + (d.actuator_length[i] - lr[:, 0]) * (hi - lo) / (lr[:, 1] - lr[:, 0])


def muscle_ids(m) -> np.ndarray:
    """Indices of `m`'s actuators with MuJoCo's muscle gain (the others are the constructed trapezius etc.)."""
    return np.flatnonzero(m.actuator_gaintype == int(mujoco.mjtGain.mjGAIN_MUSCLE))


def thelen_passive(L: np.ndarray) -> np.ndarray:
    """Passive force / F0 at normalised fibre length L (any shape): Thelen 2003 (J Biomech Eng 125:70), eq. 3,
    (exp(k_PE (L − 1) / ε0) − 1) / (exp(k_PE) − 1), zero below the optimal length."""
    L = np.asarray(L, np.float64)
    f = (np.exp(THELEN_SHAPE * (L - 1.0) / THELEN_STRAIN) - 1.0) / (np.exp(THELEN_SHAPE) - 1.0)
    return np.where(L > 1.0, f, 0.0)


def _so_terms(arm: myoarm.MyoArm, m, d, q, qd, qdd, assistance: float, passive: str = "thelen"
              ) -> tuple[np.ndarray, np.ndarray]:
    """(A (3, nu), b (3,)): static optimisation's A a = b at one step of a `user_model` (constraints disabled):
    b = inverse dynamics − assistance × gravity torque − the muscles' passive torque, by `passive`'s curve
    ("thelen": `thelen_passive`; "mujoco": MuJoCo's with myo-sim's parameters, which at the hanging arm is up to
    4× Thelen's, docs/s1_musculoskeletal.md). The position stage runs once: inverse dynamics as
    M·q̈ + bias − passive (what `mj_inverse` computes without constraints)."""
    qfull = np.empty(m.nv)
    d.qpos[:] = arm.G @ q
    d.qvel[:] = 0.0
    mujoco.mj_fwdPosition(m, d)
    mujoco.mj_fwdVelocity(m, d)
    grav = arm.G.T @ (d.qfrc_bias - d.qfrc_passive)
    d.qvel[:] = arm.G @ qd
    mujoco.mj_fwdVelocity(m, d)
    mujoco.mj_mulM(m, d, qfull, arm.G @ qdd)
    tau = arm.G.T @ (qfull + d.qfrc_bias - d.qfrc_passive) - assistance * grav
    d.act[:] = 0.0
    mujoco.mj_fwdActuation(m, d)
    bias = d.actuator_force.copy()
    d.act[:] = 1.0
    mujoco.mj_fwdActuation(m, d)
    gain = d.actuator_force - bias
    if passive == "thelen":
        i = muscle_ids(m)
        bias[i] = -m.actuator_gainprm[i, 2] * thelen_passive(fibre_length(m, d))
    elif passive != "mujoco":
        raise ValueError(f"passive must be 'thelen' or 'mujoco', got {passive!r}")
    RG = _dense_moment(m, d) @ arm.G
    return (RG * gain[:, None]).T, tau - RG.T @ bias


def excitations(arm: myoarm.MyoArm, model, q_exo: np.ndarray, dt: float, um: UserMuscles,
                assistance: float = 0.0, so_hz: float = 100.0, penalty: float = 100.0, passive: str = "thelen"
                ) -> tuple[np.ndarray, np.ndarray]:
    """Muscle inputs u (T, nu) that make `model` (a `user_model`) perform q_exo (T, 3) (exo3 coordinates, rad,
    every dt), and the torque residual (T, 3) the muscles could not supply.

    Inverse dynamics and static optimisation (`static_optimisation_batch`, lower bound um.floor) at `so_hz`
    on the movement itself (no forward simulation: the movement is the one recorded on exo3), the muscles'
    passive force by `passive`'s curve (`_so_terms`); the exoskeleton
    supplies `assistance` × the arm's gravity torque, the muscles the rest. The optimal activations are
    interpolated to every step (PCHIP: no overshoot) and the activation dynamics inverted (`invert_activation`)."""
    from scipy.interpolate import PchipInterpolator

    qm = myoarm.exo3_to_model(q_exo)
    qd, qdd = derivatives(qm, dt)
    T = len(qm)
    stride = max(1, int(round(1.0 / (so_hz * dt))))
    idx = np.unique(np.append(np.arange(0, T, stride), T - 1))
    d = mujoco.MjData(model)
    A = np.empty((len(idx), 3, model.nu))
    b = np.empty((len(idx), 3))
    for j, t in enumerate(idx):
        A[j], b[j] = _so_terms(arm, model, d, qm[t], qd[t], qdd[t], assistance, passive)
    a_k, r_k = static_optimisation_batch(A, b, lo=um.floor, penalty=penalty)
    t_all = np.arange(T) * dt
    a = np.clip(PchipInterpolator(idx * dt, a_k, axis=0)(t_all), um.floor, 1.0) if len(idx) > 1 else a_k
    u = invert_activation(a[:-1], a[1:], dt, um.params())
    u = np.concatenate([u, u[-1:]])
    residual = np.stack([np.interp(t_all, idx * dt, r_k[:, i]) for i in range(3)], 1)
    return u, residual


def lead(u: np.ndarray, delay_s: float, dt: float) -> np.ndarray:
    """What the electrodes see: the muscle input u (T, n) delay_s earlier (held at the end)."""
    k = int(round(delay_s / dt))
    return np.concatenate([u[k:], np.repeat(u[-1:], k, axis=0)]) if k else u.copy()


@functools.cache
def shared_arm() -> myoarm.MyoArm:
    """The reduced arm, built once per process (≈3 s)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # myo-sim's "attaching a spec with an empty prefix"
        return myoarm.MyoArm()


@functools.lru_cache(maxsize=4)  # a population's jobs come user by user, with two loads each
def _user_model_cached(um: UserMuscles, load_kg: float):
    return user_model(shared_arm(), um, load_kg)


def repetition_emg(job: dict, um: UserMuscles, traits: dict, dt: float, cfg: myo.MyoConfig) -> np.ndarray:
    """Raw EMG (n_emg, 9) float32 of one repetition (`population_emg`'s job dict; um, traits: its user's)."""
    arm = shared_arm()
    inputs, _ = excitations(arm, _user_model_cached(um, float(job["load_kg"])), job["q"], dt, um,
                            cfg.assistance, cfg.so_hz, passive=cfg.passive_curve)
    exc = arm.channels(lead(inputs, um.delay_s, dt))
    return emg_from_channels(np.random.default_rng(job["seed"]), exc, dt, job["n_emg"], traits, job["session"],
                             cfg, job["fatigue"], gains=traits["gains"])


def population_emg(users: list[dict], traits: list[dict], jobs: list[dict], dt: float, cfg: myo.MyoConfig,
                   workers: int | None = None):
    """Raw EMG of many repetitions, in order: an iterator of (n_emg, 9) float32 arrays, bit-identical for any
    number of `workers` (default min(4, CPUs)). Above one worker the repetitions run in that many processes, each
    building the arm once (≈3 s): inverse dynamics and static optimisation make many small calls that hold the
    GIL, so threads would not run them in parallel.

    jobs[i]: {"user": index, "q": (T, 3) the movement in exo3 coordinates every dt, "load_kg", "n_emg",
    "session", "fatigue", "seed"}. Each user's arm is `user_model(shared_arm(), user_muscles(...), load)`; the
    electrodes see `lead(u, delay)` through `emg_from_channels` with the user's channel gains."""
    ums = [user_muscles(u, t) for u, t in zip(users, traits, strict=True)]
    args = ([ums[j["user"]] for j in jobs], [traits[j["user"]] for j in jobs])
    workers = min(workers or min(4, os.cpu_count() or 1), len(jobs))
    if workers <= 1:
        yield from map(repetition_emg, jobs, *args, itertools.repeat(dt), itertools.repeat(cfg))
        return
    # joblib's loky processes: spawned (the parent runs JAX's threads, so no fork), reused between calls, and
    # no `if __name__ == "__main__"` guard needed in the user's script
    run = joblib.delayed(repetition_emg)
    yield from joblib.Parallel(n_jobs=workers, backend="loky", return_as="generator")(
        run(j, um, tr, dt, cfg) for j, um, tr in zip(jobs, *args, strict=True))
