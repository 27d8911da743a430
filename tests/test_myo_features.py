"""Offline and online features are one pipeline: the online window equals the offline window, whole."""

import numpy as np
import pytest

from tasks import myo, myo_online
from tasks import signals as S


def test_online_windows_equal_the_offline_windows_ending_at_the_same_sample():
    rng = np.random.default_rng(3)
    seconds = 2.0
    emg = rng.normal(size=(int(seconds * S.EMG_HZ), 9)).astype(np.float32)
    gyro = np.cumsum(rng.normal(size=(int(seconds * S.IMU_HZ), 9)), 0).astype(np.float32)
    enc = np.cumsum(rng.normal(size=(int(seconds * S.ENCODER_HZ), 3)), 0).astype(np.float32) * 1e-3
    fused, target = myo.process_repetition(emg, gyro, enc)
    np.testing.assert_array_equal(target, fused[:, -3:])
    online = myo_online.OnlineFeatures()
    got = 0
    for i1 in range(30, len(emg) + 1, 30):  # the study's 30-sample (16 ms) updates
        i0 = i1 - 30
        held = lambda i, fs: int(np.floor(i * fs / S.EMG_HZ + 1e-9))  # noqa: E731
        a, b = (held(i0 - 1, S.IMU_HZ) + 1 if i0 else 0), held(i1 - 1, S.IMU_HZ) + 1
        c, d = (held(i0 - 1, S.ENCODER_HZ) + 1 if i0 else 0), held(i1 - 1, S.ENCODER_HZ) + 1
        w = online.push(emg[i0:i1], gyro[a:b], np.rad2deg(enc[c:d]))
        if i1 < 481:
            assert w is None
            continue
        np.testing.assert_allclose(w, fused[i1 - 481 : i1], rtol=1e-5, atol=1e-6)  # float32 rounding
        got += 1
    assert got > 50


def test_the_horizon_setting_places_the_last_target_at_the_stated_time():
    cfg = myo.MyoConfig(horizon_ms=200.0)
    assert cfg.horizon == 5 * cfg.target_stride and abs(cfg.horizon / S.EMG_HZ * 1e3 - 200.0) < 3.0
    assert myo.default_config().horizon == 155 and myo.default_config().target_stride == 31  # 80.5 ms
    assert myo.MyoConfig(horizon_ms=52.0).horizon == 100  # the study's reading: 5 targets 20 samples apart
    with pytest.raises(ValueError, match="horizon_ms"):
        myo.MyoConfig(horizon_ms=0.0)


def test_encoders_read_in_steps_of_one_count():
    q = np.linspace(-1, 1, 20001)
    r = myo.encoder_reading(q, 4096)
    step = 2 * np.pi / 4096
    assert np.abs(r - q).max() <= step / 2 + 1e-7
    np.testing.assert_allclose(np.unique(np.round(np.diff(np.unique(r)) / step, 4)), [1.0])
