"""Post-training full-integer (int8) quantisation of the elbow stack's small networks, a numpy int8
reference inference, and export as a C header for a microcontroller sketch.

Scheme (TFLite-like, symmetric): weights int8 per tensor, s_w = max|w| / 127; activations int8 with
scales calibrated on a representative dataset (max |a| / 127); biases int32 at s_in · s_w; every
requantisation a float multiplier that the C header also gives as a fixed-point (int32 multiplier, right
shift) pair. The LSTM's gate nonlinearities are 256-entry int8 lookup tables (input at the gate's
pre-activation scale, output at 1/127); its cell state is int16. Only the network's final output is
dequantised (the predictor's scaled change; the classifier's logits, whose argmax is the class).

    q = quantize_mlp(params, calibration_x);  mlp_int8(q, x_int8)          # payload classifier
    q = quantize_lstm(params, calibration_x); lstm_int8(q, x)              # torque predictor
    write_c_header(path, {"payload": q_mlp, "torque": q_lstm})
"""

from __future__ import annotations

import pathlib

import numpy as np

from learners.export import atomic_write

Q = 127.0


def _scale(a) -> float:
    m = float(np.max(np.abs(a)))
    return m / Q if m > 0 else 1.0 / Q


def _q8(a, s) -> np.ndarray:
    return np.clip(np.round(np.asarray(a, np.float64) / s), -127, 127).astype(np.int8)


def _requant(acc, multiplier: float, lo=-127, hi=127, dtype=np.int8) -> np.ndarray:
    return np.clip(np.round(acc.astype(np.float64) * multiplier), lo, hi).astype(dtype)


def fixed_point(multiplier: float) -> tuple[int, int]:
    """TFLite's fixed-point form of a positive multiplier: (m0, shift), m0 an int32 in [2^30, 2^31), with
    multiplier ≈ m0 / 2^31 / 2^shift (a negative shift is a left shift)."""
    if multiplier <= 0:
        raise ValueError(f"requantisation multiplier must be positive, got {multiplier}")
    mant, exp = np.frexp(multiplier)  # multiplier = mant · 2^exp, mant in [0.5, 1)
    m0 = int(round(mant * (1 << 31)))
    if m0 == 1 << 31:
        m0, exp = m0 // 2, exp + 1
    return m0, int(-exp)


# -- dense network (payload classifier) ------------------------------------------------------------------
def quantize_mlp(params, calibration_x) -> dict:
    """params [(w (a, b), b (b,)), ...] with ReLU between layers; calibration_x (N, F) representative inputs."""
    layers = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in params]
    a = np.asarray(calibration_x, np.float64)
    s_in = _scale(a)
    out, s = [], s_in
    for i, (w, b) in enumerate(layers):
        a = a @ w + b
        if i < len(layers) - 1:
            a = np.maximum(a, 0.0)
        s_w, s_out = _scale(w), _scale(a)
        out.append({"w": _q8(w, s_w), "b": np.round(b / (s * s_w)).astype(np.int32), "s_w": s_w, "s_in": s,
                    "s_out": s_out, "multiplier": s * s_w / s_out})
        s = s_out
    return {"kind": "mlp", "input_scale": s_in, "layers": out}


def mlp_input(q: dict, x) -> np.ndarray:
    return _q8(x, q["input_scale"])


def mlp_int8(q: dict, x_int8) -> np.ndarray:
    """int8 inputs (N, F) → int8 logits (N, classes); integer arithmetic throughout."""
    a = np.asarray(x_int8, np.int8)
    for i, layer in enumerate(q["layers"]):
        acc = a.astype(np.int32) @ layer["w"].astype(np.int32) + layer["b"]
        a = _requant(acc, layer["multiplier"])
        if i < len(q["layers"]) - 1:
            a = np.maximum(a, 0).astype(np.int8)
    return a


def mlp_float(params, x) -> np.ndarray:
    a = np.asarray(x, np.float64)
    for i, (w, b) in enumerate(params):
        a = a @ np.asarray(w) + np.asarray(b)
        if i < len(params) - 1:
            a = np.maximum(a, 0.0)
    return a


# -- LSTM (torque predictor) ------------------------------------------------------------------------------
def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def lstm_float(params: dict, x, record: dict | None = None) -> np.ndarray:
    """Float reference of `learners.torque_predictor.apply`, batched: x (N, T) → (N,). `record` collects
    the pre-activation and cell-state magnitudes for calibration."""
    wx, wh, b = (np.asarray(params[k], np.float64) for k in ("wx", "wh", "b"))
    H = wh.shape[0]
    x = np.asarray(x, np.float64)
    h, c = np.zeros((x.shape[0], H)), np.zeros((x.shape[0], H))
    for t in range(x.shape[1]):
        z = x[:, t:t + 1] * wx[0] + h @ wh + b
        i, f, g, o = (z[:, k * H:(k + 1) * H] for k in range(4))
        c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
        h = _sigmoid(o) * np.tanh(c)
        if record is not None:
            record.setdefault("z", []).append(np.max(np.abs(z), axis=0))
            record.setdefault("c", []).append(np.max(np.abs(c)))
            record.setdefault("h", []).append(np.max(np.abs(h)))
    return (h @ np.asarray(params["wo"]) + np.asarray(params["bo"]))[:, 0]


def _lut(fn, s_in: float) -> np.ndarray:
    """int8 → int8 table of fn at input scale s_in, output scale 1/127; index = q_in + 128."""
    q = np.arange(-128, 128)
    return np.clip(np.round(fn(q * s_in) * Q), -127, 127).astype(np.int8)


def quantize_lstm(params: dict, calibration_x) -> dict:
    """params of `learners.torque_predictor`; calibration_x (N, T) representative input sequences."""
    rec: dict = {}
    lstm_float(params, calibration_x, rec)
    wx, wh, b, wo, bo = (np.asarray(params[k], np.float64) for k in ("wx", "wh", "b", "wo", "bo"))
    H = wh.shape[0]
    s_x = _scale(calibration_x)
    s_h = max(float(np.max(rec["h"])), 1e-6) / Q  # calibrated: |h| = |o·tanh(c)| is often well below 1
    z_max = np.max(np.stack(rec["z"]), axis=0)
    s_z = np.array([max(float(np.max(z_max[k * H:(k + 1) * H])), 1e-6) / Q for k in range(4)])  # per gate
    c_max = max(float(np.max(rec["c"])), 1e-6)
    s_c16 = c_max / 32767.0
    s_c8 = c_max / Q
    s_wx, s_wh, s_wo = _scale(wx), _scale(wh), _scale(wo)
    gate_scale = np.repeat(s_z, H)  # (4H,)
    return {
        "kind": "lstm", "hidden": H, "input_scale": s_x,
        "wx": _q8(wx, s_wx), "wh": _q8(wh, s_wh),
        "b": np.round(b / gate_scale).astype(np.int32),  # at the gate pre-activation scale
        "mult_x": s_x * s_wx / gate_scale, "mult_h": s_h * s_wh / gate_scale,  # (4H,) each
        "lut_sigmoid": [_lut(_sigmoid, s) for s in s_z], "lut_tanh_g": _lut(np.tanh, s_z[2]),
        "lut_tanh_c": _lut(np.tanh, s_c8),
        "s_c16": s_c16, "mult_fc": (1.0 / Q), "mult_ig": (1.0 / Q) ** 2 / s_c16, "mult_c8": s_c16 / s_c8,
        "mult_h_out": (1.0 / Q) ** 2 / s_h, "s_h": s_h,
        "wo": _q8(wo, s_wo), "out_scale": s_h * s_wo, "bo": float(bo[0]),
    }


def lstm_int8(q: dict, x) -> np.ndarray:
    """x (N, T) float lags → the predicted scaled change (N,), integer arithmetic up to the last layer."""
    H = q["hidden"]
    xq = _q8(x, q["input_scale"]).astype(np.int32)
    h = np.zeros((xq.shape[0], H), np.int32)
    c = np.zeros((xq.shape[0], H), np.int32)  # int16 range
    wx, wh = q["wx"].astype(np.int32), q["wh"].astype(np.int32)
    for t in range(xq.shape[1]):
        zx = _requant(xq[:, t:t + 1] * wx[0], q["mult_x"], -32768, 32767, np.int32)
        zh = _requant(h @ wh, q["mult_h"], -32768, 32767, np.int32)
        z = np.clip(zx + zh + q["b"], -128, 127) + 128  # LUT index
        i, f, g, o = (z[:, k * H:(k + 1) * H] for k in range(4))
        si, sf, so = (q["lut_sigmoid"][k][v].astype(np.int32) for k, v in ((0, i), (1, f), (3, o)))
        tg = q["lut_tanh_g"][g].astype(np.int32)
        c = np.clip(_requant(sf * c, q["mult_fc"], -32768, 32767, np.int32)
                    + _requant(si * tg, q["mult_ig"], -32768, 32767, np.int32), -32768, 32767)
        c8 = _requant(c, q["mult_c8"]).astype(np.int32) + 128
        h = _requant(so * q["lut_tanh_c"][c8].astype(np.int32), q["mult_h_out"]).astype(np.int32)
    return (h @ q["wo"].astype(np.int32))[:, 0] * q["out_scale"] + q["bo"]


# -- C header ----------------------------------------------------------------------------------------------
def _c_array(name: str, a, ctype: str) -> str:
    flat = np.asarray(a).ravel()
    body = ", ".join(str(int(v)) for v in flat)
    return f"static const {ctype} {name}[{flat.size}] = {{{body}}};"


def _c_mult(name: str, multipliers) -> list[str]:
    pairs = [fixed_point(float(m)) for m in np.atleast_1d(multipliers)]
    return [_c_array(f"{name}_m0", [p[0] for p in pairs], "int32_t"), _c_array(f"{name}_shift", [p[1] for p in pairs],
                                                                               "int8_t")]


def c_header(models: dict) -> str:
    """C source of the quantised networks: int8 weights, int32 biases, fixed-point requantisation
    multipliers (value = m0 / 2^31 / 2^shift) and, for the LSTM, its lookup tables."""
    lines = ["/* exolab: int8 networks of the elbow exoskeleton, generated by learners/quantize.py. */",
             "#pragma once", "#include <stdint.h>", ""]
    for name, q in models.items():
        p = name.upper()
        if q["kind"] == "mlp":
            lines.append(f"#define {p}_LAYERS {len(q['layers'])}")
            lines.append(f"static const float {p}_INPUT_SCALE = {q['input_scale']:.9e}f;")
            for i, layer in enumerate(q["layers"]):
                lines.append(f"#define {p}_L{i}_IN {layer['w'].shape[0]}")
                lines.append(f"#define {p}_L{i}_OUT {layer['w'].shape[1]}")
                lines.append(_c_array(f"{p}_L{i}_W", layer["w"], "int8_t"))
                lines.append(_c_array(f"{p}_L{i}_B", layer["b"], "int32_t"))
                lines += _c_mult(f"{p}_L{i}_MULT", layer["multiplier"])
        else:
            lines.append(f"#define {p}_HIDDEN {q['hidden']}")
            lines.append(f"static const float {p}_INPUT_SCALE = {q['input_scale']:.9e}f;")
            lines.append(f"static const float {p}_OUT_SCALE = {q['out_scale']:.9e}f;")
            lines.append(f"static const float {p}_OUT_BIAS = {q['bo']:.9e}f;")
            for k in ("wx", "wh", "wo"):
                lines.append(_c_array(f"{p}_{k.upper()}", q[k], "int8_t"))
            lines.append(_c_array(f"{p}_B", q["b"], "int32_t"))
            for k in ("mult_x", "mult_h", "mult_fc", "mult_ig", "mult_c8", "mult_h_out"):
                lines += _c_mult(f"{p}_{k.upper()}", q[k])
            for g, lut in zip("IFO", (q["lut_sigmoid"][0], q["lut_sigmoid"][1], q["lut_sigmoid"][3]), strict=True):
                lines.append(_c_array(f"{p}_LUT_SIGMOID_{g}", lut, "int8_t"))
            lines.append(_c_array(f"{p}_LUT_TANH_G", q["lut_tanh_g"], "int8_t"))
            lines.append(_c_array(f"{p}_LUT_TANH_C", q["lut_tanh_c"], "int8_t"))
        lines.append("")
    return "\n".join(lines)


def write_c_header(path, models: dict) -> pathlib.Path:
    path = pathlib.Path(path)
    atomic_write(path, c_header(models).encode())
    return path
