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


def _streams(seconds: float, seed: int = 0):
    """Random raw streams of one recording: EMG (mV), 9 gyro channels (deg/s), 3 encoder angles (rad)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * S.EMG_HZ)
    emg = rng.normal(size=(n, 9)) * (1 + np.sin(np.arange(n) / 300.0))[:, None]
    gyro = np.cumsum(rng.normal(size=(int(seconds * S.IMU_HZ), 9)), 0)
    enc = np.cumsum(rng.normal(size=(int(seconds * S.ENCODER_HZ), 3)), 0) * 1e-3
    return emg, gyro, enc


def _held(i: int, fs: float) -> int:
    """Index of the input sample at fs that EMG sample i holds."""
    return int(np.floor(i * fs / S.EMG_HZ + 1e-9))


def test_envelope_tracks_activation_amplitude():
    rng = np.random.default_rng(0)
    t = np.arange(int(2 * S.EMG_HZ)) / S.EMG_HZ
    activation = np.where(t > 1.0, 1.0, 0.2)
    raw = activation[:, None] * rng.normal(size=(t.size, 2))
    env = S.StreamingFeatures().push(raw, np.zeros((1, 0)), np.zeros((1, 3)))[:, :2]
    assert env.shape == raw.shape and np.all(env >= 0)
    lo, hi = env[int(0.5 * S.EMG_HZ) : int(1.0 * S.EMG_HZ)].mean(), env[int(1.5 * S.EMG_HZ) :].mean()
    assert hi / lo == pytest.approx(5.0, rel=0.15)


def test_the_studys_causal_envelope_lags_a_step_by_about_85_ms():
    t = np.arange(int(2 * S.EMG_HZ)) / S.EMG_HZ
    raw = np.where(t > 1.0, 1.0, 0.0)[:, None] * np.sign(np.sin(2 * np.pi * 150 * t))[:, None]
    env = S.StreamingFeatures().push(raw, np.zeros((1, 0)), np.zeros((1, 3)))[:, 0]
    final = env[-200:].mean()
    lag_ms = (np.argmax(env > 0.5 * final) / S.EMG_HZ - 1.0) * 1e3
    assert 60 < lag_ms < 110, lag_ms
    fast = S.StreamingFeatures(envelope_hz=10.0, envelope_order=2).push(raw, np.zeros((1, 0)), np.zeros((1, 3)))
    assert (np.argmax(fast[:, 0] > 0.5 * fast[-200:, 0].mean()) / S.EMG_HZ - 1.0) * 1e3 < lag_ms / 2


def test_onset_detectors_find_a_burst_and_a_motion_where_they_start():
    rng = np.random.default_rng(0)
    t = np.arange(int(1.0 * S.EMG_HZ)) / S.EMG_HZ
    emg = rng.normal(size=t.size) * np.where(t >= 0.40, 1.0, 0.1)  # a burst from 0.40 s
    on, rise = S.emg_onset_and_rise(emg, motion_on_s=0.5)
    assert 0.36 < on < 0.41 and rise > 0.5 and S.emg_onset(emg, 0.5) == on
    q = np.deg2rad(np.where(np.arange(500) / S.ENCODER_HZ >= 0.6, 5.0, 0.0))
    assert S.motion_onset(q) == pytest.approx(0.6)


def test_imu_lowpass_and_zero_order_hold_onto_emg_time():
    t = np.arange(300) / S.IMU_HZ
    x = np.stack([np.sin(2 * np.pi * 1.0 * t), np.sin(2 * np.pi * 30.0 * t)], axis=1)
    n = int(t[-1] * S.EMG_HZ)
    y = S.StreamingFeatures().push(np.zeros((n, 1)), x, np.zeros((1, 3)))[:, 1:3]
    assert np.std(y[500:, 0]) > 0.65 and np.std(y[500:, 1]) < 0.02
    enc = np.arange(int(t[-1] * S.ENCODER_HZ))[:, None] * np.ones(3)
    q = S.StreamingFeatures().push(np.zeros((n, 1)), x[:, :1], enc)[:, -3:]
    held = [_held(i, S.ENCODER_HZ) for i in range(n)]
    np.testing.assert_array_equal(q[:, 0], np.minimum(held, len(enc) - 1))  # the newest sample at or before


def test_changing_every_raw_sample_after_t_leaves_every_window_ending_by_t_unchanged():
    emg, gyro, enc = _streams(3.0)
    full = S.causal_features(emg, gyro, enc)
    for end in (600, 2500, 4000):  # the window's last EMG sample
        e2, g2, q2 = emg.copy(), gyro.copy(), enc.copy()
        e2[end + 1 :] = 99.0
        g2[_held(end, S.IMU_HZ) + 1 :] = -99.0
        q2[_held(end, S.ENCODER_HZ) + 1 :] = 7.0
        other = S.causal_features(e2, g2, q2)
        np.testing.assert_array_equal(other[: end + 1], full[: end + 1])
        assert not np.array_equal(other[end + 1 :], full[end + 1 :])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_any_chunking_of_a_stream_gives_the_whole_streams_features(seed):
    emg, gyro, enc = _streams(2.0, seed)
    whole = S.causal_features(emg, gyro, enc)
    rng = np.random.default_rng(seed)
    ends = np.unique(np.r_[np.sort(rng.integers(1, len(emg), 40)), len(emg)])
    sf, rows, i0 = S.StreamingFeatures(), [], 0
    n_in = {"imu": 0, "enc": 0}
    for i1 in ends:  # each chunk: the EMG samples [i0, i1) and every slower sample up to the same instant
        a, b = n_in["imu"], min(_held(i1 - 1, S.IMU_HZ) + 1, len(gyro))
        c, d = n_in["enc"], min(_held(i1 - 1, S.ENCODER_HZ) + 1, len(enc))
        rows.append(sf.push(emg[i0:i1], gyro[a:b], enc[c:d]))
        n_in, i0 = {"imu": b, "enc": d}, i1
    np.testing.assert_allclose(np.concatenate(rows), whole, rtol=1e-5, atol=1e-6)


def test_the_streaming_filter_is_scipys_sosfilt_bit_for_bit():
    """`sosfilt_columns` calls scipy's kernel without its validation; it must give sosfilt's numbers exactly."""
    rng = np.random.default_rng(3)
    sos = S.bandpass_sos(S.EMG_HZ, 20.0, 450.0)
    x, zi = rng.normal(size=(37, 9)), rng.normal(size=(sos.shape[0], 2, 9))
    y, z = S.sosfilt_columns(sos, x, zi)
    y0, z0 = scipy.signal.sosfilt(sos, x, axis=0, zi=zi)
    np.testing.assert_array_equal(y, y0)
    np.testing.assert_array_equal(z, z0)
    assert S._sosfilt_kernel is not None  # the pinned scipy has the kernel (else the slower public path runs)


def test_streams_must_be_two_dimensional_and_the_slow_ones_must_start_with_the_emg():
    with pytest.raises(ValueError, match="samples, channels"):
        S.StreamingFeatures().push(np.zeros(10), np.zeros((1, 9)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="deliver a sample"):
        S.StreamingFeatures().push(np.zeros((10, 9)), np.zeros((0, 9)), np.zeros((1, 3)))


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
    np.testing.assert_array_equal(y[1, :, 0], [-41.0, -43.0])  # 2 and 4 samples after the window
    with pytest.raises(ValueError, match="shorter than window"):
        S.window_starts(10, 10, 4)
