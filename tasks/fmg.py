"""A synthetic force-myography (FMG) band for payload sensing on `elbow1`.

Eight force-sensing resistors (FSRs) sit evenly around the upper arm over biceps and triceps. The muscle
forces come from the wearer's elbow torque in the MJX transparency rollouts, run with the motor off (the
payload-identification movement: the wearer carries exoskeleton and payload): biceps F_b = τ⁺/r_b, triceps
F_t = τ⁻/r_t, plus co-contraction. Each FSR's pressure is a Gaussian-weighted mix of the two muscles by its
angle to the muscle belly; the band's rotation on the arm, the strap tightness (which scales the baseline
and the coupling) and the per-sensor gain vary per donning ("session"); the reading is the FSR divider's
10-bit ADC count, which saturates, plus noise.

`dataset(robot, key, sessions)` returns features (S, P, N, 9) — 8 FSR counts and the elbow angle (rad, the
exo's encoder) — and payload class labels (S, P, N) for the classes `PAYLOAD_CLASSES_KG`.
`standardise(x)` is the start-up calibration in the spirit of SOMI: every session's channels are
standardised with the statistics of its own first, unloaded movement.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_models import elbow1 as E
from tasks import transparency as T

N_FSR = 8
PAYLOAD_CLASSES_KG = tuple(round(0.2 * i, 1) for i in range(10))  # 0.0 … 1.8 kg
R_BICEPS_M, R_TRICEPS_M = 0.035, 0.02
SAMPLE_HZ = 50.0


def muscle_forces(tau_h):
    """(biceps, triceps) forces (N) for the wearer's elbow torque tau_h (N·m); 20 N + 10 % co-contraction."""
    fb = jax.nn.relu(tau_h) / R_BICEPS_M
    ft = jax.nn.relu(-tau_h) / R_TRICEPS_M
    co = 20.0 + 0.1 * (fb + ft)
    return fb + co, ft + co


def fsr_counts(key, fb, ft, rotation_rad, tightness, gains):
    """ADC counts (T, 8) of the band for muscle forces fb, ft (T,) N."""
    phi = 2.0 * np.pi * np.arange(N_FSR) / N_FSR + rotation_rad
    wrap = lambda a: jnp.angle(jnp.exp(1j * a))  # noqa: E731
    w_b = jnp.exp(-0.5 * (wrap(phi) / 0.7) ** 2)
    w_t = jnp.exp(-0.5 * (wrap(phi - np.pi) / 0.7) ** 2)
    pressure = tightness * (5.0 + 0.05 * (fb[:, None] * w_b + ft[:, None] * w_t)) * gains  # kPa
    counts = 1023.0 * pressure / (pressure + 40.0)  # divider with a force-dependent FSR conductance
    return jnp.clip(counts + 2.0 * jax.random.normal(key, counts.shape), 0.0, 1023.0)


def dataset(robot: E.Elbow1, key, sessions: int = 10, periods_s=(1.6, 2.4),
            payloads_kg=PAYLOAD_CLASSES_KG) -> tuple[np.ndarray, np.ndarray]:
    """features (S, P, N, 9), labels (S, P, N) int (index into payloads_kg): every session sees every
    payload, one flexion-extension per movement period, sampled at SAMPLE_HZ. Put the unloaded movement
    first: `standardise` calibrates on it."""
    every = int(round(1.0 / (SAMPLE_HZ * robot.dt)))
    motions = []
    for period in periods_s:
        p = T.Protocol(cycles=1, period_s=period)

        def one(m, p=p):
            tr = T.rollout(robot, E.default_admittance(m), {"payload_kg": m, "control_on": jnp.float32(0.0)}, p)
            return tr["tau_h"][::every], tr["theta"][::every]

        motions.append(jax.jit(jax.vmap(one))(jnp.asarray(payloads_kg, jnp.float32)))
    tau = jnp.concatenate([m[0] for m in motions], axis=1)  # (P, N)
    theta = jnp.concatenate([m[1] for m in motions], axis=1)
    k_rot, k_tight, k_gain, k_noise = jax.random.split(key, 4)
    rot = jax.random.uniform(k_rot, (sessions,), minval=-0.35, maxval=0.35)
    tight = jax.random.uniform(k_tight, (sessions,), minval=0.7, maxval=1.3)
    gains = 1.0 + 0.15 * jax.random.normal(k_gain, (sessions, N_FSR))

    def session(k, r, t, g):
        def payload(kp, tau_p, th):
            fb, ft = muscle_forces(tau_p)
            return jnp.concatenate([fsr_counts(kp, fb, ft, r, t, g), th[:, None]], axis=1)

        return jax.vmap(payload)(jax.random.split(k, tau.shape[0]), tau, theta)

    x = jax.jit(jax.vmap(session))(jax.random.split(k_noise, sessions), rot, tight, gains)
    labels = np.broadcast_to(np.arange(len(payloads_kg))[None, :, None], x.shape[:3])
    return np.asarray(x), np.array(labels)


def standardise(x: np.ndarray) -> np.ndarray:
    """Per session, FSR channels standardised with the session's first (unloaded) movement; angle kept."""
    calib = x[:, 0, :, :N_FSR]  # (S, N, 8)
    mu, sd = calib.mean(axis=1), calib.std(axis=1) + 1e-3
    out = x.copy()
    out[..., :N_FSR] = (x[..., :N_FSR] - mu[:, None, None]) / sd[:, None, None]
    return out
