"""The elbow exoskeleton's learned parts: the LSTM torque predictor, the FMG band and the payload classifier."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import robot_for

from learners import payload_classifier as PC
from learners import torque_predictor as TP
from tasks import fmg


def _sines(n, length=1200, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(length) * 0.002
    return [a * np.sin(2 * np.pi * f * t + ph) + b for a, f, ph, b in
            zip(rng.uniform(1, 4, n), rng.uniform(0.3, 0.8, n), rng.uniform(0, 6, n), rng.uniform(-1, 1, n),
                strict=True)]


def test_windows_are_differenced_scaled_lags_and_the_five_step_change():
    scaler = TP.Scaler(lo=0.0, hi=10.0)
    x, y, s_now = TP.windows([np.arange(11.0)], scaler)  # s = 0.2·τ − 1; every diff = 0.2
    np.testing.assert_allclose(x, 0.2, atol=1e-6)
    np.testing.assert_allclose(y, 5 * 0.2, atol=1e-6)  # s[t+5] − s[t]
    np.testing.assert_allclose(s_now, scaler.scale(np.arange(3.0, 6.0)), atol=1e-6)
    with pytest.raises(ValueError, match="constant"):
        TP.Scaler.fit([np.ones(10)])


def test_lstm_predicts_ten_ms_ahead_better_than_holding_the_last_value():
    train, test = _sines(12), _sines(3, seed=1)
    scaler = TP.Scaler.fit(train)
    x, y, _ = TP.windows(train, scaler)
    params, hist = TP.train(jax.random.PRNGKey(0), x, y, hidden=8, epochs=8)
    assert hist[-1] < hist[0]
    r = TP.evaluate(params, scaler, test)
    assert r["lstm_rmse_nm"] < 0.5 * r["hold_rmse_nm"], r


def test_feedforward_stream_equals_the_windowed_prediction():
    stream = _sines(1)[0][:200]
    scaler = TP.Scaler.fit([stream])
    params = TP.init(jax.random.PRNGKey(1), 4)
    init, step = TP.feedforward(params, scaler)
    _, preds = jax.lax.scan(lambda c, tau: step(c, tau)[::-1], init(), jnp.asarray(stream, jnp.float32))
    x, _, s_now = TP.windows([stream], scaler)
    want = np.asarray(TP.predict(params, scaler, x, s_now))
    # the stream's step at index t has the diffs ending at t, i.e. the window whose current index is t
    np.testing.assert_allclose(np.asarray(preds)[3:3 + want.size], want, rtol=1e-4, atol=1e-4)


def test_classifier_learns_separable_classes_and_cross_validates_by_session():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(4, 9)) * 3
    y = np.broadcast_to(np.arange(4)[None, :, None], (5, 4, 30))
    x = centres[y] + 0.3 * rng.normal(size=y.shape + (9,))
    cv = PC.cross_validate(jax.random.PRNGKey(0), x, y, 4, folds=5, epochs=15, batch=32)
    assert cv["accuracy"] > 0.95 and cv["vote_accuracy"] == 1.0
    assert cv["confusion"].sum() == y.size and cv["confusion"].shape == (4, 4)
    with pytest.raises(ValueError, match="folds"):
        PC.cross_validate(jax.random.PRNGKey(0), x, y, 4, folds=6)


def test_fmg_band_reads_heavier_payloads_as_more_biceps_pressure():
    robot = robot_for("elbow1")
    x, y = fmg.dataset(robot, jax.random.PRNGKey(0), sessions=2, periods_s=(0.6,), payloads_kg=(0.0, 0.6, 1.2))
    assert x.shape == (2, 3, 30, 9) and y.shape == (2, 3, 30) and np.all(np.isfinite(x))
    assert np.all((x[..., :8] >= 0) & (x[..., :8] <= 1023))
    anterior = x[..., [0, 1, 7]].mean(axis=(2, 3))  # sensors nearest the biceps (0 rad) per session, payload
    assert np.all(np.diff(anterior, axis=1) > 0), anterior
    xs = fmg.standardise(x)
    np.testing.assert_allclose(xs[:, 0, :, :8].mean(axis=1), 0.0, atol=1e-4)
    np.testing.assert_array_equal(xs[..., 8], x[..., 8])
