"""A synthetic motor-imagery generator in the shape of BCI Competition IV 2a (the embedded default).

Each (subject, session) is one continuous `Recording` with the dataset's events, so the same segmentation
and preprocessing run on synthetic and real data. Per trial: start beep at 0 s, cue at 2 s, imagery to 6 s,
a 1.5–2.5 s break; 6 runs of 48 trials (12 per class, shuffled).

The signal at the 22 electrodes is
- 1/f background (pink noise, spatially smoothed by volume conduction), ≈ 10 µV;
- sensorimotor mu (8–12 Hz) and beta (13–30 Hz) rhythms from sources under C3, C4, Cz, C5 and C6 projected
  through a Gaussian head kernel; from 0.5 s after the cue until 6 s their amplitude changes by class —
  event-related desynchronisation (ERD) at the contralateral hand area (C4 for the left hand, C3 for the
  right), at Cz for the feet, at the lateral sites C5/C6 for the tongue, with a weaker synchronisation
  (ERS) over the other hand area;
- eye blinks (frontal, and on the 3 EOG channels) and muscle bursts (broadband, lateral), 50 Hz line noise.
Trials whose imagery period overlaps a muscle burst get the expert artefact mark (event 1023).

Subjects differ in rhythm frequencies, ERD depth (some barely modulate), source locations (SD 2 cm),
head-kernel width and channel gains; sessions of one subject differ less (gains, depth, noise, a small
shift) — enough that a decoder trained on other subjects does worse than one trained on the same subject.
Deterministic from (seed, subject, session).
"""

from __future__ import annotations

import numpy as np
from scipy import fft as sp_fft

from tasks.eeg import EEG_CHANNELS, EV_CUES, EV_NEW_RUN, EV_REJECTED, EV_TRIAL, FS_HZ, POSITIONS_M, Recording

SOURCES = ("C3", "C4", "Cz", "C5", "C6")
# amplitude factor of each source during imagery, per class (rows) — < 1 ERD, > 1 ERS; scaled by subject depth
_PATTERN = np.array([
    # C3    C4    Cz    C5    C6
    [0.15, -1.0, 0.0, 0.0, -0.3],  # left hand: ERD over the right hemisphere
    [-1.0, 0.15, 0.0, -0.3, 0.0],  # right hand: ERD over the left hemisphere
    [0.25, 0.25, -1.0, 0.0, 0.0],  # feet: ERD at the vertex, ERS over the hand areas
    [0.0, 0.0, 0.15, -1.0, -1.0],  # tongue: ERD at the lateral sites
])
TRIALS_PER_RUN, RUNS = 48, 6


def _subject_params(rng: np.random.Generator) -> dict:
    return {
        "f_mu": rng.uniform(8.5, 11.5), "f_beta": rng.uniform(16.0, 24.0),
        "depth": rng.uniform(0.55, 0.95), "beta_share": rng.uniform(0.2, 0.6),
        "shift": rng.normal(0.0, 0.02, (len(SOURCES), 2)), "kernel": rng.uniform(0.03, 0.05),
        "gain": rng.lognormal(0.0, 0.4, len(EEG_CHANNELS)), "rhythm": rng.uniform(10.0, 18.0),
        "class_depth": rng.uniform(0.6, 1.3, len(_PATTERN)),
    }


def _session_params(rng: np.random.Generator, p: dict) -> dict:
    q = dict(p)
    q["depth"] = p["depth"] * rng.uniform(0.8, 1.2)
    q["shift"] = p["shift"] + rng.normal(0.0, 0.004, p["shift"].shape)
    q["gain"] = p["gain"] * rng.lognormal(0.0, 0.08, p["gain"].shape)
    q["noise"] = rng.uniform(5.0, 8.0)
    q["f_mu"] = p["f_mu"] + rng.normal(0.0, 0.2)
    return q


def _coloured(rng, shape, fs, f_lo=None, f_hi=None, pink=False):
    """Unit-variance noise (…, S): pink (1/f power) or band-limited to [f_lo, f_hi] Hz, via the FFT."""
    n = sp_fft.next_fast_len(shape[-1], real=True)
    spec = sp_fft.rfft(rng.standard_normal((*shape[:-1], n)), axis=-1)
    f = sp_fft.rfftfreq(n, 1.0 / fs)
    if pink:
        gain = 1.0 / np.sqrt(np.maximum(f, 0.5))
    else:
        gain = np.exp(-0.5 * ((f - 0.5 * (f_lo + f_hi)) / (0.5 * (f_hi - f_lo))) ** 2)
    x = sp_fft.irfft(spec * gain, n=n, axis=-1)[..., : shape[-1]]
    return x / x.std(axis=-1, keepdims=True)


def _head_kernel(src_xy, sigma):
    d = np.linalg.norm(POSITIONS_M[:, None] - src_xy[None], axis=-1)  # (22, n_src)
    return np.exp(-0.5 * (d / sigma) ** 2)


def _schedule(rng, fs):
    """Trial starts (samples), classes (N,) 0..3, run starts, total samples."""
    starts, classes, runs, t = [], [], [], int(2 * fs)
    for _ in range(RUNS):
        runs.append(t)
        t += int(3 * fs)
        order = rng.permutation(np.repeat(np.arange(4), TRIALS_PER_RUN // 4))
        for c in order:
            starts.append(t)
            classes.append(c)
            t += int((6.0 + rng.uniform(1.5, 2.5)) * fs)
    return np.array(starts), np.array(classes), np.array(runs), t + int(2 * fs)


def recording(seed: int, subject: int, session: int, fs: float = FS_HZ) -> Recording:
    """The synthetic session `session` (0 = T, 1 = E) of subject 1..n; signals (S, 25) µV."""
    p = _session_params(np.random.default_rng([seed, subject, 1000 + session]),
                        _subject_params(np.random.default_rng([seed, subject])))
    rng = np.random.default_rng([seed, subject, session])
    starts, classes, runs, n = _schedule(rng, fs)
    t = np.arange(n) / fs

    # background: pink noise per channel, smoothed over the scalp
    smooth = _head_kernel(POSITIONS_M, 0.03)
    smooth /= np.linalg.norm(smooth, axis=1, keepdims=True)
    eeg = p["noise"] * (smooth @ _coloured(rng, (len(EEG_CHANNELS), n), fs, pink=True))

    # sensorimotor rhythms with class-dependent ERD/ERS envelopes
    src_xy = np.array([POSITIONS_M[EEG_CHANNELS.index(s)] for s in SOURCES]) + p["shift"]
    env = np.ones((len(SOURCES), n))
    ramp = np.clip((np.arange(int(4.0 * fs)) / fs - 0.5) / 0.5, 0.0, 1.0)  # 2.0 → 6.0 s after start
    for s0, c in zip(starts, classes, strict=True):
        factor = 1.0 + p["depth"] * p["class_depth"][c] * _PATTERN[c] * rng.uniform(0.8, 1.2)
        seg = slice(s0 + int(2 * fs), s0 + int(6 * fs))
        env[:, seg] = 1.0 + (np.maximum(factor, 0.05)[:, None] - 1.0) * ramp[None]
    mu = _coloured(rng, (len(SOURCES), n), fs, p["f_mu"] - 1.0, p["f_mu"] + 1.0)
    beta = _coloured(rng, (len(SOURCES), n), fs, p["f_beta"] - 2.5, p["f_beta"] + 2.5)
    rhythm = p["rhythm"] * env * ((1 - p["beta_share"]) * mu + p["beta_share"] * beta)
    eeg += _head_kernel(src_xy, p["kernel"]) @ rhythm

    # eye blinks (frontal decay) and muscle bursts (lateral, broadband)
    eog = 2.0 * rng.standard_normal((3, n))
    frontal = np.exp((POSITIONS_M[:, 1] - POSITIONS_M[:, 1].max()) / 0.03)
    half = int(0.5 * fs)
    for b in rng.integers(half, n - half, int(0.25 * t[-1])):
        seg = slice(b - half, b + half)
        blink = rng.uniform(80, 200) * np.exp(-0.5 * ((np.arange(-half, half) / fs) / rng.uniform(0.05, 0.1)) ** 2)
        eog[:, seg] += np.array([0.8, 1.0, 0.8])[:, None] * blink
        eeg[:, seg] += frontal[:, None] * 0.5 * blink
    lateral = np.exp(-0.5 * ((np.abs(POSITIONS_M[:, 0]) - 0.105) / 0.03) ** 2)
    muscle = np.zeros(n, bool)
    for tm in rng.uniform(0, t[-1], int(0.02 * t[-1])):
        seg = slice(int(tm * fs), int(min(tm + rng.uniform(0.3, 1.0), t[-1]) * fs))
        side = np.where(POSITIONS_M[:, 0] * rng.choice([-1, 1]) > 0, 1.0, 0.3)
        burst = rng.uniform(20, 50) * _coloured(rng, (seg.stop - seg.start,), fs, 30.0, 110.0)
        eeg[:, seg] += (lateral * side)[:, None] * burst[None]
        muscle[seg] = True
    eeg += rng.uniform(2.0, 5.0, (len(EEG_CHANNELS), 1)) * np.sin(2 * np.pi * 50.0 * t + rng.uniform(0, 6.3))
    eeg *= p["gain"][:, None]

    rejected = np.array([muscle[s0 + int(2 * fs): s0 + int(6 * fs)].any() for s0 in starts])
    ev = [(EV_NEW_RUN, r, 0) for r in runs]
    ev += [(EV_TRIAL, s0, int(2 * fs)) for s0 in starts]
    ev += [(EV_CUES[c], s0 + int(2 * fs), int(1.25 * fs)) for s0, c in zip(starts, classes, strict=True)]
    ev += [(EV_REJECTED, s0, int(6 * fs)) for s0, r in zip(starts, rejected, strict=True) if r]
    ev.sort(key=lambda e: (e[1], e[0] != EV_TRIAL))
    typ, pos, dur = (np.array(a) for a in zip(*ev, strict=True))
    return Recording(np.concatenate([eeg, eog]).T.astype(np.float32), typ, pos, dur, subject, session, fs)
