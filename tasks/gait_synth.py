"""Synthetic walks from two leg-worn accelerometers, with exactly known heel strikes (the embedded default).

`walk(seed, subject, duration_s, severity)` returns a `tasks.gait.GaitRecording` (T, 2, 3) in m/s², sensor
axes x forward, y lateral, z along the shank. The walk is a sequence of bouts: straight walking at a
cadence, step length and foot lift drawn per bout; U-turns (shorter, slower steps with lateral acceleration);
irregular steps (jittered step times, occasional hesitations); standing pauses; and, with probability growing
with `severity` (0 = healthy, 1 = marked Parkinsonian gait), shuffling (short, fast, low steps) and freezing
episodes (1–4 s of 4–7 Hz trembling with no heel strike). Each leg's signal is built from its own strides —
gravity projected through the shank's pitch (backwards at toe-off, forwards at heel strike), the swing's
forward and vertical acceleration, a damped heel-strike impact — then rotated by the subject's sensor
mounting, with sensor noise and drift. Signals are made at 400 Hz and decimated to `fs` with an anti-alias
filter. Subject-level parameters (mounting, impact stiffness, asymmetry, noise) come from `subject`; the walk
itself from `seed`.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from tasks.gait import G, GaitRecording

_FS_SIM = 400.0


def _subject(subject: int) -> dict:
    r = np.random.default_rng([7, subject])
    return {"pitch": r.uniform(-12, 12, 2), "roll": r.uniform(-10, 10, 2), "impact": r.uniform(12, 30),
            "impact_hz": r.uniform(18, 30), "asym": r.uniform(0.9, 1.1), "noise": r.uniform(0.08, 0.3),
            "cadence": r.uniform(95, 120), "step": r.uniform(0.55, 0.75)}


def _events(rng, subj: dict, duration_s: float, severity: float) -> tuple[list, list]:
    """Heel strikes [(t, side, step_length, lift, turning)] and freezing intervals [(t0, t1)]."""
    t, side = rng.uniform(0.8, 1.5), int(rng.integers(2))
    events, freezes = [], []
    while t < duration_s - 1.0:
        shuffle = rng.random() < 0.7 * severity
        cadence = subj["cadence"] * rng.uniform(0.85, 1.15) * (1.25 if shuffle else 1.0)
        length = subj["step"] * rng.uniform(0.8, 1.15) * (0.45 if shuffle else 1.0)
        lift = rng.uniform(0.05, 0.09) * (0.35 if shuffle else 1.0)
        n_steps = int(rng.integers(6, 20))
        turn_at = n_steps if rng.random() > 0.5 else int(rng.integers(2, n_steps))
        n_turn = int(rng.integers(4, 7))
        for k in range(n_steps + (n_turn if turn_at < n_steps else 0)):
            turning = turn_at <= k < turn_at + n_turn
            dt = 60.0 / cadence * (1.25 if turning else 1.0) * (1 + 0.05 * rng.standard_normal())
            if rng.random() < 0.04 + 0.06 * severity:
                dt *= rng.uniform(1.3, 1.8)  # hesitation
            t += max(dt, 0.3)
            if t >= duration_s - 1.0:
                break
            events.append((t, side, length * (0.5 if turning else 1.0), lift, turning))
            side = 1 - side
        if rng.random() < 0.8 * severity:  # freezing of gait, then resume
            t0 = t + 0.2
            t = t0 + rng.uniform(1.0, 4.0)
            freezes.append((t0, t))
        elif rng.random() < 0.3:  # standing pause
            t += rng.uniform(1.0, 2.5)
    return events, freezes


def _leg(tt: np.ndarray, strikes: list, subj: dict, side: int, rng) -> np.ndarray:
    """(T, 3) specific force in the shank frame for one leg from its own heel strikes."""
    pitch = np.zeros_like(tt)  # shank angle from vertical (rad), + = forward
    lin = np.zeros((tt.size, 3))
    for i, (t_hs, _, length, lift, turning) in enumerate(strikes):
        prev = strikes[i - 1][0] if i else t_hs - 1.1
        stride = min(t_hs - prev, 2.0)
        swing = 0.4 * stride
        amp = np.deg2rad(22.0) * (length / 0.65) * subj["asym"] ** side
        # swing: the shank swings from -amp (toe-off) to +amp (heel strike)
        m = (tt >= t_hs - swing) & (tt < t_hs)
        tau = (tt[m] - (t_hs - swing)) / swing
        pitch[m] = -amp * np.cos(np.pi * tau)
        lin[m, 0] += 0.5 * 2 * length * 2 * np.pi / swing**2 * np.sin(2 * np.pi * tau)
        lin[m, 2] += lift * 2 * np.pi**2 / swing**2 * np.cos(2 * np.pi * tau)
        if turning:
            lin[m, 1] += rng.choice([-1, 1]) * rng.uniform(2, 4) * np.sin(np.pi * tau)
        # stance until the next toe-off: back from +amp to -amp
        nxt = strikes[i + 1][0] if i + 1 < len(strikes) else t_hs + 1.0
        stance = max(min(nxt - t_hs, 2.0) - 0.4 * min(nxt - t_hs, 2.0), 0.05)
        m = (tt >= t_hs) & (tt < t_hs + stance)
        pitch[m] = amp * np.cos(np.pi * (tt[m] - t_hs) / stance)
        # heel-strike impact: a damped oscillation along the shank and forward
        m = (tt >= t_hs) & (tt < t_hs + 0.15)
        s = tt[m] - t_hs
        imp = subj["impact"] * (length / 0.65) ** 1.5 * np.exp(-s / 0.025) * np.sin(2 * np.pi * subj["impact_hz"] * s)
        lin[m, 2] += imp
        lin[m, 0] -= 0.5 * imp
    pitch = signal.savgol_filter(pitch, 41, 2)  # smooth the phase joins
    return lin + G * np.stack([np.sin(pitch), np.zeros_like(pitch), np.cos(pitch)], axis=1)


def _mount(a: np.ndarray, pitch_deg: float, roll_deg: float) -> np.ndarray:
    p, r = np.deg2rad(pitch_deg), np.deg2rad(roll_deg)
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return a @ (rx @ ry).T


def walk(seed: int, subject: int = 0, duration_s: float = 60.0, severity: float = 0.5,
         fs: float = 100.0) -> GaitRecording:
    """A deterministic synthetic walk: acc (T, 2, 3) m/s² at `fs`, exact heel strikes, one bout per recording
    (labels from the first to the last heel strike)."""
    if not 0.0 <= severity <= 1.0:
        raise ValueError(f"severity must be in [0, 1] (0 = healthy, 1 = marked Parkinsonian gait), got {severity}")
    if duration_s < 5.0:
        raise ValueError(f"a synthetic walk needs at least 5 s, got {duration_s}")
    rng = np.random.default_rng([seed, subject, 11])
    subj = _subject(subject)
    events, freezes = _events(rng, subj, duration_s, severity)
    tt = np.arange(0.0, duration_s, 1.0 / _FS_SIM)
    acc = np.zeros((tt.size, 2, 3))
    for side in (0, 1):
        mine = [e for e in events if e[1] == side]
        acc[:, side] = _mount(_leg(tt, mine, subj, side, rng), subj["pitch"][side], subj["roll"][side])
    for t0, t1 in freezes:  # trembling in place, legs out of phase
        m = (tt >= t0) & (tt < t1)
        f, a = rng.uniform(4, 7), rng.uniform(1.0, 3.0)
        env = np.sin(np.pi * (tt[m] - t0) / (t1 - t0))
        for side in (0, 1):
            acc[m, side, 0] += a * env * np.sin(2 * np.pi * f * tt[m] + np.pi * side)
            acc[m, side, 2] += 0.5 * a * env * np.sin(2 * np.pi * f * tt[m] + np.pi * side + 0.7)
    acc += subj["noise"] * rng.standard_normal(acc.shape)
    acc += 0.2 * np.sin(2 * np.pi * rng.uniform(0.01, 0.05) * tt)[:, None, None]  # slow drift
    ratio = int(round(_FS_SIM)), int(round(fs))
    out = signal.resample_poly(acc, ratio[1], ratio[0], axis=0) if ratio[0] != ratio[1] else acc
    hs = np.array([int(round(e[0] * fs)) for e in events], np.int64)
    sides = np.array([e[1] for e in events], np.int64)
    if hs.size < 4:
        raise ValueError(f"the walk (seed {seed}) has fewer than 4 heel strikes; make it longer")
    return GaitRecording(f"synthetic/s{subject}/w{seed}", f"synthetic{subject}", float(fs), out,
                         ("left_leg", "right_leg"), hs, sides, np.array([[hs[0], hs[-1]]]))


def walks(seeds, subjects, duration_s: float = 60.0, severity: float = 0.5, fs: float = 100.0) -> list:
    """One walk per (seed, subject) pair."""
    return [walk(int(s), int(u), duration_s, severity, fs) for s, u in zip(seeds, subjects, strict=True)]
