"""One simulated user of the myoelectric dataset, online: the wearer's muscles as a controller, their EMG as a stream.

The offline generator (`tasks.myo`) records a whole repetition and then synthesises its EMG; here the same user
(`myo.user_traits`: moment arms, muscle gains, electrode placement, crosstalk, electromechanical delay) acts in
real time beside the exoskeleton:

- `human_torque(robot, model, data, plan, lead_s, assist)` (jit): the offline generator's human law,
  (1 − assist) g(q*) + 40 (q* − q̂) + 4 (q̇* − q̇), saturated at `myo.MAX_TORQUE_NM`. As offline, the torque
  acts at once (lead_s = 0, q̂ = q) and the EMG leads it by the electromechanical delay: the EMG of time t
  comes from the torque the wearer will produce at t + emd, from the plan there and the state predicted
  as far (lead_s = emd, q̂ = q + emd q̇);
- `EmgSynth(traits, cfg, seed, session, fatigue)`: raw EMG (n, 9) in mV, sample by sample, from the drive:
  the same activation, carrier noise bands, electrode blend, mains and sensor noise as `myo._emg`, with the
  carrier filters' state kept between calls (`sosfilt` with `zi`) so consecutive chunks join seamlessly.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import scipy.signal

from tasks import myo
from tasks import signals as S

HUMAN_KP, HUMAN_KD = 40.0, 4.0  # N·m/rad, N·m·s/rad: the offline generator's human PD


def human_torque(robot, model, data, plan_q, plan_qd, lead_s: float, assist: float):
    """The wearer's joint torque (3,) N·m: the offline generator's law on the plan point (plan_q, plan_qd rad,
    rad/s) and the state predicted `lead_s` ahead, q̂ = q + lead_s q̇ (lead_s = 0: the torque acting now)."""
    q_hat = data.qpos + lead_s * data.qvel
    tau = ((1.0 - assist) * robot.gravity_torque(model, data, plan_q) + HUMAN_KP * (plan_q - q_hat)
           + HUMAN_KD * (plan_qd - data.qvel))
    cap = jnp.asarray(myo.MAX_TORQUE_NM, jnp.float32)
    return jnp.clip(tau, -cap, cap)


class EmgSynth:
    """Streaming raw EMG of one user and session: `__call__(drive (n, 3) N·m at the EMG rate) -> (n, 9) mV`."""

    def __init__(self, traits: dict, cfg: myo.MyoConfig, seed: int, session: int = 0, fatigue: float = 0.5):
        if not 0 <= session < cfg.n_sessions:
            raise ValueError(f"session must be in 0..{cfg.n_sessions - 1}, got {session}")
        self.traits, self.cfg, self.session, self.fatigue = traits, cfg, session, fatigue
        self.rng = np.random.default_rng(seed)
        self.sos = myo.carrier_bands()
        n = len(myo.MUSCLES)
        self.zi = [np.zeros((s.shape[0], 2, n)) for s in self.sos]
        # the carriers' stationary std, to scale them as the offline generator does (it divides by the
        # std of each whole repetition's noise)
        probe = np.random.default_rng(0).normal(size=(int(20 * S.EMG_HZ), 1))
        self.std = [float(scipy.signal.sosfilt(s, probe, axis=0)[int(S.EMG_HZ):].std()) for s in self.sos]
        self.phase = self.rng.uniform(0, 2 * np.pi)
        self.n = 0

    def __call__(self, drive: np.ndarray) -> np.ndarray:
        drive = np.asarray(drive, np.float64).reshape(-1, 3)
        m = len(drive)
        act = myo.activation(drive, self.traits)
        bands = []
        for i, s in enumerate(self.sos):
            y, self.zi[i] = scipy.signal.sosfilt(s, self.rng.normal(size=(m, act.shape[1])), axis=0, zi=self.zi[i])
            bands.append(y / self.std[i])
        mix = 0.6 * self.fatigue
        source = act * (1.0 + 0.3 * self.fatigue) * (np.sqrt(1 - mix) * bands[0] + np.sqrt(mix) * bands[1]) * 0.5
        emg = myo.electrodes(source, self.traits, self.session, self.cfg)
        t = (self.n + np.arange(m)) / S.EMG_HZ
        self.n += m
        mains = self.cfg.mains_mv * (1 + self.session) * np.sin(2 * np.pi * 50.0 * t + self.phase)[:, None]
        return (emg + mains + self.cfg.noise_mv * self.rng.normal(size=emg.shape)).astype(np.float32)


def user_model(robot, user: dict, traits: dict, load_kg: float):
    """One user's exo3 model (their Winter segments, `load_kg` in the hand, gravity tilted by their posture's
    lean): the same model `myo.make_dataset` simulates them in."""
    from mjx_models import exo3

    model, _ = exo3.users(robot, [user["height_cm"]], [user["mass_kg"]], [load_kg])
    lean = np.deg2rad(traits["lean_deg"])
    gravity = jnp.asarray([9.81 * np.sin(lean), 0.0, -9.81 * np.cos(lean)], jnp.float32)
    fields = ("body_mass", "body_ipos", "body_inertia", "body_pos", "site_pos")
    return model.tree_replace({**{k: getattr(model, k)[0] for k in fields}, "opt.gravity": gravity})


class OnlineFeatures:
    """The decoder's fused input, online: `push(emg (n, 9) mV, gyro (m, G) deg/s, encoders (k, 3) deg)` with the
    samples that arrived since the last call → the newest window (window, 21), or None until `window` EMG samples
    have arrived. The same `signals.StreamingFeatures` as the offline generator (`myo.process_repetition`), so
    from the stream's first sample on, every window equals the offline window ending at the same sample.
    """

    def __init__(self, cfg: myo.MyoConfig | None = None, window: int | None = None, gyro_columns=None):
        cfg = cfg or myo.default_config()
        self.stream = S.StreamingFeatures(**myo.feature_options(cfg))
        self.buf = np.zeros((window or cfg.window, 21), np.float32)
        self.n = 0
        self.gyro_columns = None if gyro_columns is None else list(gyro_columns)  # of a wider IMU frame
        self.started = False

    def push(self, emg, gyro, encoders_deg) -> np.ndarray | None:
        """The streams start together: EMG that arrives before the IMU and encoders have each delivered a sample
        is dropped (a live rig's streams start at different instants)."""
        gyro = np.asarray(gyro)
        if self.gyro_columns is not None:
            if gyro.ndim != 2:
                raise ValueError(f"gyro must be (samples, channels), got shape {gyro.shape}")
            gyro = gyro[:, self.gyro_columns]
        if not self.started:
            if not (len(gyro) and len(encoders_deg)):
                return None
            self.started = True
        rows = self.stream.push(emg, gyro, np.deg2rad(np.asarray(encoders_deg, np.float64)))
        w = len(self.buf)
        self.buf = np.concatenate([self.buf, rows])[-w:]
        self.n += len(rows)
        return self.buf.copy() if self.n >= w else None
