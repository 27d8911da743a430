"""The signal pipeline: filters' frequency responses, envelope, resampling, z-score, window gathering."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from tasks import signals as S


def test_emg_bandpass_passes_the_band_and_rejects_outside():
    sos = S.bandpass_sos(S.EMG_HZ)
    w, h = scipy.signal.sosfreqz(sos, worN=[5.0, 100.0, 300.0, 900.0], fs=S.EMG_HZ)
    gain = np.abs(h)
    assert gain[1] > 0.95 and gain[2] > 0.95 and gain[0] < 0.05 and gain[3] < 0.1
    with pytest.raises(ValueError, match="fs/2"):
        S.bandpass_sos(500.0, 20, 450)


def test_envelope_tracks_activation_amplitude():
    rng = np.random.default_rng(0)
    t = np.arange(int(2 * S.EMG_HZ)) / S.EMG_HZ
    activation = np.where(t > 1.0, 1.0, 0.2)
    raw = activation[:, None] * rng.normal(size=(t.size, 2))
    env = S.emg_envelope(raw)
    assert env.shape == raw.shape and np.all(env >= 0)
    lo, hi = env[int(0.3 * S.EMG_HZ) : int(0.8 * S.EMG_HZ)].mean(), env[int(1.3 * S.EMG_HZ) :].mean()
    assert hi / lo == pytest.approx(5.0, rel=0.15)


def test_imu_lowpass_and_upsampling():
    t = np.arange(300) / S.IMU_HZ
    x = np.stack([np.sin(2 * np.pi * 1.0 * t), np.sin(2 * np.pi * 30.0 * t)], axis=1)
    y = S.imu_lowpass(x)
    assert np.std(y[50:-50, 0]) > 0.65 and np.std(y[50:-50, 1]) < 0.02
    n_out = int(t[-1] * S.EMG_HZ)
    up = S.resample_to(x[:, :1], S.IMU_HZ, S.EMG_HZ, n_out)
    t_out = np.arange(n_out) / S.EMG_HZ
    np.testing.assert_allclose(up[:, 0], np.sin(2 * np.pi * t_out), atol=2e-3)


def test_zscore_uses_given_statistics():
    x = np.random.default_rng(1).normal(3.0, 2.0, size=(1000, 4))
    m, s = S.zscore_fit(x)
    z = S.zscore_apply(x, m, s)
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(z.std(0), 1, atol=1e-4)


def test_gather_windows_under_jit_matches_slicing():
    sig = jnp.arange(200.0).reshape(100, 2)
    tgt = -jnp.arange(100.0)[:, None]
    starts = S.window_starts(100, window=10, horizon=4, stride=30)
    np.testing.assert_array_equal(starts, [0, 30, 60])
    w, y = jax.jit(lambda s: S.gather_windows(sig, tgt, s, 10, 4, target_stride=2))(jnp.asarray(starts))
    assert w.shape == (3, 10, 2) and y.shape == (3, 2, 1)
    np.testing.assert_array_equal(w[1], sig[30:40])
    np.testing.assert_array_equal(y[1, :, 0], [-40.0, -42.0])
    with pytest.raises(ValueError, match="shorter than window"):
        S.window_starts(10, 10, 4)
