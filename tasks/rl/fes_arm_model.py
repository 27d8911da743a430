"""The FES study's learned arm model: a 20-minute ramp acquisition on `fes_elbow` and a 9-tanh-unit net fitted to it.

Protocol (the study's): pulse-width ramps 0 → peak → 0 µs on the biceps, then the triceps, then both
(co-contraction), 5 s of rest between ramps, repeated for `duration_s`; peaks drawn in [200, 400] µs.
Model input (7,): φ (rad), φ̇ (rad/s), φ̈ (rad/s²), pulse widths / 400 (2,), stimulation histories h^ch (2,, s);
output: the change of (φ, φ̇, φ̈) over one control period. h^ch accumulates the time channel ch has been on
(pulse width > `ON_US`) and returns to 0 when it is off. `open_loop_error` validates the model over whole
open-loop rollouts (its own predictions fed back) against the MJX arm on held-out stimulation sequences
(`held_out_sequences`).
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from mjx_models.fes_elbow import FesElbow

ON_US = 10.0


def protocol(key: jax.Array, duration_s: float = 1200.0, dt: float = 0.05, ramp_s: float = 2.0,
             rest_s: float = 5.0, max_us: float = 400.0) -> np.ndarray:
    """Pulse widths (T, 2) µs of the ramp acquisition, T = duration_s / dt."""
    n = int(round(duration_s / dt))
    up = np.linspace(0.0, 1.0, int(round(ramp_s / dt)), endpoint=False)
    ramp = np.concatenate([up, 1.0 - up, np.zeros(int(round(rest_s / dt)))])
    masks = ((1.0, 0.0), (0.0, 1.0), (1.0, 1.0))  # biceps, triceps, co-contraction
    n_ramps = -(-n // ramp.size)
    peaks = np.asarray(jax.random.uniform(key, (n_ramps,), minval=200.0, maxval=max_us))
    pw = np.concatenate([np.outer(ramp, masks[i % 3]) * peaks[i] for i in range(n_ramps)])
    return pw[:n].astype(np.float32)


def histories(pw: jax.Array, dt: float) -> jax.Array:
    """h^ch (T, 2) s before each step: time each channel has been continuously on."""

    def step(h, p):
        return jnp.where(p > ON_US, h + dt, 0.0), h

    return jax.lax.scan(step, jnp.zeros(2), pw)[1]


def next_history(h: jax.Array, pw: jax.Array, dt: float) -> jax.Array:
    return jnp.where(pw > ON_US, h + dt, 0.0)


def acquire(robot: FesElbow, pw: jax.Array) -> jax.Array:
    """Run the protocol on the MJX arm: kinematics (T + 1, 3) = (φ, φ̇, φ̈) before each step and after the last."""

    def step(s, p):
        s = robot.step(s, p)
        return s, s.obs[:3]

    s0 = robot.reset(jax.random.PRNGKey(0))
    return jnp.concatenate([s0.obs[None, :3], jax.lax.scan(step, s0, pw)[1]])


class _Net(nn.Module):
    hidden: int = 9

    @nn.compact
    def __call__(self, x):
        return nn.Dense(3)(nn.tanh(nn.Dense(self.hidden)(x)))


@struct.dataclass
class ArmModel:
    """Fitted network and its normalisation; `step(kin (3,), pw (2,) µs, h (2,))` → next kin (3,)."""

    params: dict
    in_mean: jax.Array
    in_std: jax.Array
    out_mean: jax.Array
    out_std: jax.Array
    hidden: int = struct.field(pytree_node=False, default=9)

    def step(self, kin, pw, h):
        x = (jnp.concatenate([kin, pw / 400.0, h]) - self.in_mean) / self.in_std
        return kin + _Net(self.hidden).apply(self.params, x) * self.out_std + self.out_mean


@dataclasses.dataclass(frozen=True)
class FitConfig:
    duration_s: float = 1200.0
    hidden: int = 9
    steps: int = 3000
    lr: float = 1e-2
    val_fraction: float = 0.2


def fit_arm_model(key: jax.Array, config: FitConfig = FitConfig(), robot: FesElbow | None = None):
    """Acquire on the MJX arm and fit the network (full-batch Adam on the first 80 % of the recording).

    Returns (ArmModel, report) with report: n_samples, train/val one-step RMSE of φ (deg) and of φ̇ (deg/s).
    """
    robot = robot or FesElbow()
    k_proto, k_init = jax.random.split(key)
    pw = jnp.asarray(protocol(k_proto, config.duration_s, robot.dt))
    kin = jax.jit(acquire, static_argnums=0)(robot, pw)
    h = histories(pw, robot.dt)
    x = jnp.concatenate([kin[:-1], pw / 400.0, h], axis=1)
    y = kin[1:] - kin[:-1]
    n_train = int(round((1 - config.val_fraction) * x.shape[0]))
    in_mean, in_std = x[:n_train].mean(0), x[:n_train].std(0) + 1e-6
    out_mean, out_std = y[:n_train].mean(0), y[:n_train].std(0) + 1e-6
    xn, yn = (x - in_mean) / in_std, (y - out_mean) / out_std
    net = _Net(config.hidden)
    opt = optax.adam(optax.cosine_decay_schedule(config.lr, config.steps))
    params = net.init(k_init, xn[:1])
    loss = lambda p, a, b: jnp.mean((net.apply(p, a) - b) ** 2)

    def train_step(carry, _):
        p, s = carry
        g = jax.grad(loss)(p, xn[:n_train], yn[:n_train])
        u, s = opt.update(g, s, p)
        return (optax.apply_updates(p, u), s), None

    (params, _), _ = jax.jit(lambda c: jax.lax.scan(train_step, c, None, length=config.steps))(
        (params, opt.init(params)))
    model = ArmModel(params, in_mean, in_std, out_mean, out_std, config.hidden)
    err = (net.apply(params, xn) - yn) * out_std
    rmse = lambda e: np.degrees(np.sqrt(np.mean(np.asarray(e) ** 2, axis=0)))
    tr, va = rmse(err[:n_train]), rmse(err[n_train:])
    report = {"n_samples": int(x.shape[0]), "train_rmse_deg": float(tr[0]), "val_rmse_deg": float(va[0]),
              "train_rmse_deg_s": float(tr[1]), "val_rmse_deg_s": float(va[1])}
    return model, report


def held_out_sequences(key: jax.Array, n: int, steps: int = 60, dt: float = 0.05, min_hold_s: float = 0.25,
                       max_hold_s: float = 1.0, max_us: float = 400.0) -> np.ndarray:
    """n stimulation sequences (n, steps, 2) µs unlike the ramp protocol: per channel, pulse widths held
    piecewise constant at levels uniform in [0, max_us] for uniform [min_hold_s, max_hold_s] each, as a
    controller's bang-and-hold commands are; a quarter of the levels are 0 (channel off)."""
    k_len, k_lvl, k_off = jax.random.split(key, 3)
    n_seg = int(np.ceil(steps * dt / min_hold_s)) + 1
    lengths = np.asarray(jax.random.randint(k_len, (n, 2, n_seg), int(round(min_hold_s / dt)),
                                            int(round(max_hold_s / dt)) + 1))
    levels = np.asarray(jax.random.uniform(k_lvl, (n, 2, n_seg), maxval=max_us))
    levels = np.where(np.asarray(jax.random.uniform(k_off, (n, 2, n_seg))) < 0.25, 0.0, levels)
    seg = np.stack([np.stack([np.repeat(levels[i, c], lengths[i, c])[:steps] for c in range(2)], -1)
                    for i in range(n)])
    return seg.astype(np.float32)


def model_rollout(model: ArmModel, kin0: jax.Array, pw: jax.Array, dt: float,
                  limits: jax.Array | None = None) -> jax.Array:
    """Open-loop rollout of the learned model from kin0 (3,) under pw (T, 2) µs: kin (T + 1, 3), each step fed
    the model's own previous prediction; angles clipped to `limits` (2,) rad (and φ̇, φ̈ zeroed there) as
    `FesReach` does."""

    def step(c, p):
        kin, h = c
        nxt = model.step(kin, p, h)
        if limits is not None:
            phi = jnp.clip(nxt[0], limits[0], limits[1])
            nxt = jnp.where(phi == nxt[0], nxt, jnp.stack([phi, 0.0, 0.0]))
        return (nxt, next_history(h, p, dt)), nxt

    _, kin = jax.lax.scan(step, (kin0, jnp.zeros(2)), pw)
    return jnp.concatenate([kin0[None], kin])


def open_loop_error(model: ArmModel, robot: FesElbow, pw: jax.Array) -> dict:
    """The learned model against the MJX arm over whole open-loop rollouts from rest (`robot`'s relaxed angle,
    fresh muscles) under pw (n, T, 2) µs.

    Returns rmse_deg (n,): RMS angle error over each rollout; final_deg (n,): |error| at its end; max_deg (n,);
    and their means (rmse_deg_mean, final_deg_mean, max_deg_mean), all in degrees.
    """
    pw = jnp.asarray(pw, jnp.float32)
    true = jax.jit(jax.vmap(lambda p: acquire(robot, p)))(pw)  # (n, T + 1, 3)
    limits = jnp.asarray(robot.mj_model.jnt_range[0], jnp.float32)
    pred = jax.jit(jax.vmap(lambda k, p: model_rollout(model, k, p, robot.dt, limits)))(true[:, 0], pw)
    e = np.degrees(np.abs(np.asarray(pred[..., 0] - true[..., 0])))
    out = {"rmse_deg": np.sqrt((e**2).mean(1)), "final_deg": e[:, -1], "max_deg": e.max(1)}
    return {**{k: v.tolist() for k, v in out.items()}, **{f"{k}_mean": float(v.mean()) for k, v in out.items()}}
