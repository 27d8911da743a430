"""The myoelectric study's signal pipeline: causal streaming features, z-score, windows.

`StreamingFeatures` is the one feature extractor, offline and online: causal
Butterworth second-order sections (`scipy.signal.sosfilt` with its state
carried from chunk to chunk) and a zero-order-hold resampler onto EMG time
(each EMG sample takes the newest IMU / encoder sample at or before it), so a
window's features never depend on a sample after the window ends, and a
repetition processed whole or chunk by chunk gives the same features.
Windowing is pure JAX: windows are gathered by index inside jit and never
materialised.

Rates of the study's hardware (Delsys Trigno): EMG 1925.125 Hz, IMU 148.148 Hz,
encoders 500 Hz. A 250 ms window at the EMG rate is 481 samples, read every 30
samples (~16 ms).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.signal
from jax import lax, vmap

EMG_HZ = 1925.125
IMU_HZ = 148.148
ENCODER_HZ = 500.0
WINDOW_S = 0.250
STRIDE_SAMPLES = 30


def bandpass_sos(fs: float, lo: float = 20.0, hi: float = 450.0, order: int = 4) -> np.ndarray:
    """Butterworth band-pass as second-order sections (the study's EMG 20–450 Hz)."""
    if not 0 < lo < hi < fs / 2:
        raise ValueError(f"band {lo}–{hi} Hz must lie inside (0, fs/2 = {fs / 2:.1f} Hz)")
    return _butter(order, (lo, hi), "bandpass", fs).copy()


def lowpass_sos(fs: float, cutoff: float, order: int = 4) -> np.ndarray:
    """Butterworth low-pass as second-order sections."""
    if not 0 < cutoff < fs / 2:
        raise ValueError(f"cutoff {cutoff} Hz must lie inside (0, fs/2 = {fs / 2:.1f} Hz)")
    return _butter(order, cutoff, "lowpass", fs).copy()


@functools.lru_cache(maxsize=64)
def _butter(order: int, cutoff, btype: str, fs: float) -> np.ndarray:
    """scipy's Butterworth design, cached: the dataset generator asks for the same few filters thousands of times."""
    return scipy.signal.butter(order, cutoff, btype=btype, fs=fs, output="sos")


try:  # scipy's C kernel of `sosfilt`, without the per-call validation (≈0.1 ms: most of a 16 ms chunk's cost)
    from scipy.signal._sosfilt import _sosfilt as _sosfilt_kernel
except ImportError:  # another scipy: the public function (the same numbers, slower)
    _sosfilt_kernel = None


def sosfilt_columns(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`scipy.signal.sosfilt(sos, x, axis=0, zi=zi)` for float64 x (n, c) and zi (sections, 2, c): the filtered
    x and the new state."""
    if _sosfilt_kernel is None:
        return scipy.signal.sosfilt(sos, x, axis=0, zi=zi)
    xt = np.array(x.T, np.float64, order="C")
    state = np.ascontiguousarray(np.transpose(zi, (2, 0, 1)), np.float64)
    _sosfilt_kernel(np.asarray(sos, np.float64), xt, state)  # in place, signal by signal
    return xt.T, np.transpose(state, (1, 2, 0))


class StreamingFeatures:
    """Raw EMG (mV), gyroscope (deg/s) and encoder (rad) chunks → the fused (n, 9 + G + 3) input at the EMG rate.

    EMG: band-pass (`band`), full-wave rectification, low-pass envelope (`envelope_hz`, order
    `envelope_order`; the study's 4th-order 5 Hz delays the envelope by about 85 ms); IMU: low-pass
    (`imu_hz`); every filter causal, its state kept between calls. IMU and encoder samples are held onto EMG
    time: EMG sample i (time i / EMG_HZ) takes input sample floor(i · fs_in / EMG_HZ), or the newest one
    received when that has not arrived yet. The IMU filter starts from the steady state of its first sample,
    the EMG filters from rest.

    `push(emg (n, 9), gyro (m, G), enc (k, 3))` → fused rows (n, 9 + G + 3) of the n new EMG samples; the
    chunks of one call cover the same stretch of time (any split of a stream gives the same rows, to float
    rounding). The encoder columns (the last three) are the measured joint angles.
    """

    def __init__(self, band=(20.0, 450.0), envelope_hz: float = 5.0, envelope_order: int = 4, imu_hz: float = 5.0):
        self.band_sos = bandpass_sos(EMG_HZ, *band)
        self.env_sos = lowpass_sos(EMG_HZ, envelope_hz, envelope_order)
        self.imu_sos = lowpass_sos(IMU_HZ, imu_hz)
        self.zi_band = self.zi_env = self.zi_imu = None
        self.n_emg = 0
        self.hold = {"imu": _Hold(IMU_HZ), "enc": _Hold(ENCODER_HZ)}

    def push(self, emg, gyro, enc) -> np.ndarray:
        emg, gyro, enc = (np.asarray(a, np.float64) for a in (emg, gyro, enc))
        for name, a in (("emg", emg), ("gyro", gyro), ("enc", enc)):
            if a.ndim != 2:
                raise ValueError(f"{name} must be (samples, channels), got shape {a.shape}")
        if self.zi_band is None:
            self.zi_band = np.zeros((self.band_sos.shape[0], 2, emg.shape[1]))
            self.zi_env = np.zeros((self.env_sos.shape[0], 2, emg.shape[1]))
        x, self.zi_band = sosfilt_columns(self.band_sos, emg, self.zi_band)
        env, self.zi_env = sosfilt_columns(self.env_sos, np.abs(x), self.zi_env)
        if len(gyro):
            if self.zi_imu is None:
                self.zi_imu = scipy.signal.sosfilt_zi(self.imu_sos)[:, :, None] * gyro[0]
            gyro, self.zi_imu = sosfilt_columns(self.imu_sos, gyro, self.zi_imu)
        idx = self.n_emg + np.arange(len(emg))
        self.n_emg += len(emg)
        gyr = self.hold["imu"].push(gyro, idx)
        q = self.hold["enc"].push(enc, idx)
        return np.concatenate([np.maximum(env, 0.0), gyr, q], axis=1).astype(np.float32)


class _Hold:
    """Zero-order hold of a stream at fs onto EMG sample indices (causal: never a sample after the index's time)."""

    def __init__(self, fs: float):
        self.fs, self.base, self.buf = fs, 0, None  # buf[j] is input sample base + j

    def push(self, x: np.ndarray, emg_idx: np.ndarray) -> np.ndarray:
        self.buf = x if self.buf is None else np.concatenate([self.buf, x])
        if not len(self.buf):
            raise ValueError("a stream must deliver a sample before the first EMG sample it is held onto")
        j = np.floor(emg_idx * (self.fs / EMG_HZ) + 1e-9).astype(np.int64) - self.base
        j = np.clip(j, 0, len(self.buf) - 1)
        out = self.buf[j]
        keep = int(j[-1]) if len(j) else 0
        self.buf, self.base = self.buf[keep:], self.base + keep
        return out


def causal_features(emg, gyro, enc, **options) -> np.ndarray:
    """One whole recording through a fresh `StreamingFeatures(**options)`: (len(emg), 9 + G + 3)."""
    return StreamingFeatures(**options).push(emg, gyro, enc)


def motion_onset(q: np.ndarray, threshold_deg: float = 2.0) -> float:
    """Motion onset (s) of a joint's encoder stream `q` (n,) rad at ENCODER_HZ: its first excursion of
    `threshold_deg` from the first sample."""
    return float(np.argmax(np.abs(q - q[0]) > np.deg2rad(threshold_deg)) / ENCODER_HZ)


def emg_onset(emg: np.ndarray, motion_on_s: float, settle_s: float = 0.15, fraction: float = 0.2) -> float:
    """EMG onset (s) of one raw channel `emg` (n,) at EMG_HZ, measured offline as an analyst would: the 10 Hz
    zero-phase envelope of the rectified signal crossing `fraction` of its rise above the rest level (the median
    over [settle_s, settle_s + 0.1] s, after the arm settles) between `settle_s` and 0.3 s after `motion_on_s`."""
    return emg_onset_and_rise(emg, motion_on_s, settle_s, fraction)[0]


def emg_onset_and_rise(emg: np.ndarray, motion_on_s: float, settle_s: float = 0.15,
                       fraction: float = 0.2) -> tuple[float, float]:
    """`emg_onset` and the envelope's rise above its rest level in that segment (the channel's units)."""
    env = scipy.signal.sosfiltfilt(lowpass_sos(EMG_HZ, 10.0), np.abs(emg))
    t = np.arange(len(env)) / EMG_HZ
    seg = (t > settle_s) & (t < motion_on_s + 0.3)
    base = np.median(env[(t > settle_s) & (t < settle_s + 0.1)])
    rise = env[seg].max() - base
    return float(t[seg][np.argmax(env[seg] > base + fraction * rise)]), float(rise)


def zscore_fit(x: np.ndarray, axis=0, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std over `axis` (of training data only), std floored at eps."""
    x = np.asarray(x)
    return x.mean(axis=axis).astype(np.float32), np.maximum(x.std(axis=axis), eps).astype(np.float32)


def zscore_apply(x, mean, std):
    """(x − mean) / std, broadcasting over the leading axes."""
    return (x - mean) / std


def window_starts(length: int, window: int, horizon: int, stride: int = STRIDE_SAMPLES) -> np.ndarray:
    """Start indices of every full window (with `horizon` future target samples) in a stream."""
    last = length - window - horizon
    if last < 0:
        raise ValueError(f"stream of {length} samples is shorter than window {window} + horizon {horizon}")
    return np.arange(0, last + 1, stride)


def gather_windows(signal, targets, starts, window: int, horizon: int, target_stride: int = 1):
    """Windows (M, window, C) and future targets (M, horizon // target_stride, D) at `starts` (M,).

    `signal` (L, C) and `targets` (L, D) are one stream; the targets are the samples target_stride,
    2·target_stride, …, horizon samples after the window's last sample. Works under jit and vmap.
    """

    def one(s):
        w = lax.dynamic_slice_in_dim(signal, s, window, axis=0)
        y = lax.dynamic_slice_in_dim(targets, s + window, horizon, axis=0)[target_stride - 1 :: target_stride]
        return w, y

    return vmap(one)(starts)
