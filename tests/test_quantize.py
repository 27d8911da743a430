"""learners.quantize: int8 arithmetic matches the float networks closely, and the C header compiles."""

import shutil
import subprocess

import jax
import numpy as np
import pytest

from learners import payload_classifier as PC
from learners import quantize as QZ
from learners import torque_predictor as TP


@pytest.mark.parametrize("m", [0.3, 1.7e-4, 0.9999, 2.5])
def test_fixed_point_multiplier_round_trips(m):
    m0, shift = QZ.fixed_point(m)
    assert 2**30 <= m0 < 2**31
    assert m0 / 2**31 / 2.0**shift == pytest.approx(m, rel=1e-8)
    with pytest.raises(ValueError, match="positive"):
        QZ.fixed_point(0.0)


@pytest.fixture(scope="module")
def classifier():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(4, 9)) * 3
    y = np.repeat(np.arange(4), 150)
    x = centres[y] + 0.6 * rng.normal(size=(600, 9))
    params, _ = PC.train(jax.random.PRNGKey(0), x, y, 4, epochs=10, batch=32)
    return [(np.asarray(w), np.asarray(b)) for w, b in params], x, y


def test_int8_classifier_agrees_with_the_float_one(classifier):
    params, x, y = classifier
    q = QZ.quantize_mlp(params, x[::3])
    assert all(layer["w"].dtype == np.int8 and layer["b"].dtype == np.int32 for layer in q["layers"])
    pred_f = np.argmax(QZ.mlp_float(params, x), -1)
    pred_q = np.argmax(QZ.mlp_int8(q, QZ.mlp_input(q, x)), -1)
    assert np.mean(pred_f == pred_q) > 0.97
    assert np.mean(pred_q == y) > 0.9


def test_int8_lstm_tracks_the_float_predictor():
    rng = np.random.default_rng(0)
    t = np.arange(1200) * 0.002
    streams = [a * np.sin(2 * np.pi * f * t + p) for a, f, p in
               zip(rng.uniform(1, 4, 8), rng.uniform(0.3, 0.8, 8), rng.uniform(0, 6, 8), strict=True)]
    sc = TP.Scaler.fit(streams)
    x, y, _ = TP.windows(streams, sc)
    params = {k: np.asarray(v) for k, v in TP.train(jax.random.PRNGKey(0), x, y, hidden=8, epochs=6)[0].items()}
    f = QZ.lstm_float(params, x)
    np.testing.assert_allclose(f, np.asarray(jax.vmap(TP.apply, in_axes=(None, 0))(params, x)), atol=1e-5)
    q = QZ.quantize_lstm(params, x[::10])
    i8 = QZ.lstm_int8(q, x)
    # within the target's own spread, and far better than predicting no change
    assert np.sqrt(np.mean((i8 - f) ** 2)) < 0.5 * np.std(y)
    assert np.sqrt(np.mean((i8 - y) ** 2)) < 0.6 * np.sqrt(np.mean(y**2))


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler on this machine")
def test_c_header_compiles(classifier, tmp_path):
    params, x, _ = classifier
    lstm = TP.init(jax.random.PRNGKey(0), 4)
    lstm = {k: np.asarray(v) for k, v in lstm.items()}
    header = QZ.write_c_header(tmp_path / "nets.h", {"payload": QZ.quantize_mlp(params, x),
                                                      "torque": QZ.quantize_lstm(lstm, np.random.default_rng(0)
                                                                                 .normal(size=(64, 3)) * 0.01)})
    src = tmp_path / "main.c"
    src.write_text(f'#include "{header}"\nint main(void) {{ return PAYLOAD_L0_W[0] + TORQUE_WH[0] + '
                   "TORQUE_LUT_TANH_C[0] + (int)TORQUE_MULT_X_m0[0]; }\n")
    subprocess.run(["cc", "-Wall", "-Werror", "-Wno-unused-const-variable", "-c", str(src), "-o",
                    str(tmp_path / "main.o")], check=True)
