"""The elbow exoskeleton's torque predictor: an LSTM that looks 5 steps (10 ms) ahead in the
inverse-dynamics torque stream, as the research document built it.

Pipeline: torque τ (N·m) → scaled to [−1, 1] with training min/max (s) → differenced (d[t] = s[t] − s[t−1]);
the LSTM reads the current and two preceding differences (d[t−2], d[t−1], d[t]) and predicts the scaled
change over the horizon, s[t+5] − s[t]; reverse differencing (add s[t]) and scaling give τ̂[t+5].

Parameters are a plain dict (wx (1, 4H), wh (H, 4H), b (4H,), wo (H, 1), bo (1,); gates i, f, g, o) so that
`learners.quantize` can turn them into int8 and a C header.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

LAGS = 3
HORIZON = 5


@dataclasses.dataclass(frozen=True)
class Scaler:
    """Affine map of torque (N·m) to [−1, 1] over the training range."""

    lo: float
    hi: float

    @classmethod
    def fit(cls, streams) -> Scaler:
        lo, hi = min(float(np.min(s)) for s in streams), max(float(np.max(s)) for s in streams)
        if not hi > lo:
            raise ValueError(f"torque stream is constant ({lo} N·m); nothing to scale")
        return cls(lo, hi)

    def scale(self, tau):
        return 2.0 * (tau - self.lo) / (self.hi - self.lo) - 1.0

    def unscale(self, s):
        return (s + 1.0) * 0.5 * (self.hi - self.lo) + self.lo


def windows(streams, scaler: Scaler) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Supervised pairs from torque streams (a sequence of (T_r,) arrays, N·m): x (N, 3) differenced scaled
    lags, y (N,) scaled change over HORIZON steps, s_now (N,) the current scaled torque."""
    xs, ys, ss = [], [], []
    for stream in streams:
        s = scaler.scale(np.asarray(stream, np.float32))
        d = np.diff(s)  # d[k] = s[k+1] − s[k]
        t = np.arange(LAGS, s.shape[0] - HORIZON)  # current index t: the diffs ending at t are d[t-3..t-1]
        xs.append(np.stack([d[t - LAGS + j] for j in range(LAGS)], axis=-1))
        ys.append(s[t + HORIZON] - s[t])
        ss.append(s[t])
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ss)


def init(key, hidden: int = 16) -> dict:
    k1, k2, k3 = jax.random.split(key, 3)
    h = hidden
    return {"wx": jax.random.normal(k1, (1, 4 * h)) * 0.5, "wh": jax.random.normal(k2, (h, 4 * h)) / np.sqrt(h),
            "b": jnp.zeros(4 * h).at[h:2 * h].set(1.0), "wo": jax.random.normal(k3, (h, 1)) / np.sqrt(h),
            "bo": jnp.zeros(1)}


def apply(params: dict, x) -> jax.Array:
    """Predicted scaled change () from the lags x (3,)."""
    h_dim = params["wh"].shape[0]

    def cell(carry, xt):
        h, c = carry
        z = xt * params["wx"][0] + h @ params["wh"] + params["b"]
        i, f, g, o = (z[k * h_dim:(k + 1) * h_dim] for k in range(4))
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        return (h, c), None

    zero = jnp.zeros(h_dim)
    (h, _), _ = jax.lax.scan(cell, (zero, zero), x)
    return (h @ params["wo"] + params["bo"])[0]


def train(key, x, y, hidden: int = 16, epochs: int = 30, lr: float = 3e-3, batch: int = 256) -> tuple[dict, list]:
    """Adam on the MSE of scaled changes; one jitted epoch (shuffled minibatches in a lax.scan).
    Returns (params, per-epoch training MSE)."""
    x, y = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)
    n_batches = x.shape[0] // batch
    if n_batches < 1:
        raise ValueError(f"need at least {batch} training windows, got {x.shape[0]}")
    k_init, k_data = jax.random.split(key)
    params = init(k_init, hidden)
    opt = optax.adam(lr)
    y_std = jnp.std(y) + 1e-8  # train on a unit-variance target, predict in the original scale

    def loss(p, xb, yb):
        return jnp.mean((jax.vmap(apply, in_axes=(None, 0))(p, xb) - yb) ** 2)

    wrap = lambda p: {**p, "wo": p["wo"] / y_std, "bo": p["bo"] / y_std}  # noqa: E731
    unwrap = lambda p: {**p, "wo": p["wo"] * y_std, "bo": p["bo"] * y_std}  # noqa: E731

    @jax.jit
    def epoch(p, opt_state, k):
        idx = jax.random.permutation(k, x.shape[0])[: n_batches * batch].reshape(n_batches, batch)

        def step(carry, b):
            p, s = carry
            mse, g = jax.value_and_grad(loss)(p, x[b], y[b] / y_std)
            u, s = opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), mse

        (p, opt_state), ls = jax.lax.scan(step, (p, opt_state), idx)
        return p, opt_state, jnp.mean(ls)

    p = wrap(params)
    opt_state = opt.init(p)
    history = []
    for k in jax.random.split(k_data, epochs):
        p, opt_state, mse = epoch(p, opt_state, k)
        history.append(float(mse) * float(y_std) ** 2)
    return unwrap(p), history


def predict(params: dict, scaler: Scaler, x, s_now) -> jax.Array:
    """τ̂[t+5] (N,) N·m from lags x (N, 3) and the current scaled torque s_now (N,)."""
    return scaler.unscale(s_now + jax.vmap(apply, in_axes=(None, 0))(params, jnp.asarray(x)))


def evaluate(params: dict, scaler: Scaler, streams) -> dict:
    """RMSE (N·m) of τ̂[t+5] against τ[t+5] on torque streams, and of holding the last value τ[t]."""
    x, y, s_now = windows(streams, scaler)
    target = scaler.unscale(s_now + y)
    pred = np.asarray(predict(params, scaler, x, s_now))
    hold = scaler.unscale(s_now)
    rmse = lambda a: float(np.sqrt(np.mean((a - target) ** 2)))  # noqa: E731
    return {"lstm_rmse_nm": rmse(pred), "hold_rmse_nm": rmse(hold), "windows": int(x.shape[0])}


def feedforward(params: dict, scaler: Scaler):
    """A `tasks.transparency` feed-forward: the LSTM's τ̂[t+5] from the inverse-dynamics stream so far."""

    def init_carry():
        return jnp.full(LAGS + 1, scaler.scale(0.0), jnp.float32)

    def step(hist, tau_id):
        hist = jnp.concatenate([hist[1:], scaler.scale(tau_id)[None]])
        return scaler.unscale(hist[-1] + apply(params, jnp.diff(hist))), hist

    return init_carry, step
