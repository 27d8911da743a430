"""EEG preprocessing as the study did it: 0.5–50 Hz band-pass, 50 Hz notch, per-channel standardisation.

Filters run on each trial window, zero-phase (scipy.signal `sosfiltfilt` with odd padding) for offline
evaluation and in the demo's command loop, which only ever sees the current window; `causal=True` filters
forward only (`sosfilt`), as `benchmarks/bci_e2e_latency.py` times it.
`Standardiser.fit` takes training trials only; the test trials are transformed with those statistics.
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
from scipy import signal

from tasks.eeg import FS_HZ

BAND_HZ = (0.5, 50.0)
NOTCH_HZ = 50.0


@cache
def _filters(fs: float, band: tuple[float, float], notch: float | None):
    sos = [signal.butter(4, band, btype="bandpass", fs=fs, output="sos")]
    if notch:
        sos.append(signal.tf2sos(*signal.iirnotch(notch, Q=30.0, fs=fs)))
    return np.concatenate(sos)


def filter_trials(x: np.ndarray, fs: float = FS_HZ, band=BAND_HZ, notch: float | None = NOTCH_HZ,
                  causal: bool = False) -> np.ndarray:
    """x (…, C, W) µV → band-passed and notched (…, C, W) float32, along the last axis: zero-phase
    (`sosfiltfilt`, the offline convention) or, with causal=True, forward only (`sosfilt`), as a loop that
    must not wait for samples after the window's end filters."""
    x = np.asarray(x, np.float64)
    if x.shape[-1] < 64:
        raise ValueError(f"window of {x.shape[-1]} samples is too short to filter (need ≥ 64)")
    sos = _filters(float(fs), tuple(band), notch)
    return (signal.sosfilt(sos, x, axis=-1) if causal else signal.sosfiltfilt(sos, x, axis=-1)).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Standardiser:
    """Per-channel mean and SD (C,) from training trials."""

    mean: np.ndarray
    std: np.ndarray

    @staticmethod
    def fit(x_train: np.ndarray) -> Standardiser:
        """x_train (N, C, W) → statistics over trials and time, per channel."""
        x = np.asarray(x_train, np.float64)
        return Standardiser(x.mean(axis=(0, 2)).astype(np.float32),
                            np.maximum(x.std(axis=(0, 2)), 1e-6).astype(np.float32))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean[:, None]) / self.std[:, None]).astype(np.float32)
