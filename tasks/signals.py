"""The myoelectric study's signal pipeline as reusable pure functions.

Offline filtering uses zero-phase scipy.signal second-order sections (the
recorded streams are processed whole before windows are cut); windowing is
pure JAX: windows are gathered by index inside jit and never materialised.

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


def emg_envelope(raw: np.ndarray, fs: float = EMG_HZ, band=(20.0, 450.0), envelope_hz: float = 5.0) -> np.ndarray:
    """Raw EMG (T, C) → band-pass, full-wave rectification, low-pass envelope (T, C)."""
    x = scipy.signal.sosfiltfilt(bandpass_sos(fs, *band), np.asarray(raw, np.float64), axis=0)
    env = scipy.signal.sosfiltfilt(lowpass_sos(fs, envelope_hz), np.abs(x), axis=0)
    return np.maximum(env, 0.0).astype(np.float32)


def imu_lowpass(gyro: np.ndarray, fs: float = IMU_HZ, cutoff: float = 5.0) -> np.ndarray:
    """IMU channels (T, C) → the study's 5 Hz zero-phase low-pass."""
    return scipy.signal.sosfiltfilt(lowpass_sos(fs, cutoff), np.asarray(gyro, np.float64), axis=0).astype(np.float32)


def resample_to(x: np.ndarray, fs_in: float, fs_out: float, n_out: int) -> np.ndarray:
    """Linear interpolation of (T, C) sampled at fs_in onto n_out samples at fs_out (upsampling)."""
    x = np.asarray(x, np.float64)
    t_in = np.arange(x.shape[0]) / fs_in
    t_out = np.arange(n_out) / fs_out
    return np.stack([np.interp(t_out, t_in, x[:, c]) for c in range(x.shape[1])], axis=1).astype(np.float32)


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

    `signal` (L, C) and `targets` (L, D) are one stream; a target block starts
    right after its window ends. Works under jit and vmap (dynamic slices).
    """

    def one(s):
        w = lax.dynamic_slice_in_dim(signal, s, window, axis=0)
        y = lax.dynamic_slice_in_dim(targets, s + window, horizon, axis=0)[::target_stride]
        return w, y

    return vmap(one)(starts)
