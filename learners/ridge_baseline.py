"""The field's standard myoelectric regressor beside the networks: ridge regression on window features.

Linear (ridge) regression from EMG amplitude features to joint angles is the usual reference method of
simultaneous and proportional myoelectric control (Hahne et al. 2014, IEEE TNSRE 22:269). Here each window
(W, C), z-scored with the training statistics, becomes the features [its last sample (C), its mean over the last
`recent` samples (C), 1], and the regression predicts what the networks predict: the correction (T, D), in
z-scored target units, to an extrapolation of the encoder channels (`learners.kinematic_baselines`), or the
angles themselves without one.

Two protocols, both scored on the learners' query windows (`make_evaluator`'s key, k_shot and windows):

- pooled: one regression fitted on windows of the training tasks, applied to every test task as is;
- per-user calibration: a regression fitted on each test task's support windows alone, the new user's calibration
  recording, as a myoelectric interface is set up in practice.

The ridge penalty of each is chosen from `LAMBDAS` on the training tasks only (pooled: fit on half the training
tasks, validate on the other half; calibration: each training task's own support → query).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from learners.kinematic_baselines import _scores, predict, weights
from learners.maml import rmse_deg

LAMBDAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
RECENT = 64  # samples averaged into the second feature block (33 ms at 1925 Hz)


def features(x, sig_stats, recent: int = RECENT, channels=None):
    """Raw windows x (..., W, C) → features (..., 2C' + 1): last sample and mean of the last `recent`, z-scored,
    of the C' input `channels` (None: all C)."""
    mean, std = sig_stats
    if channels is not None:
        channels = np.asarray(channels)  # a static index: the statistics may be numpy arrays
        x, mean, std = x[..., channels], mean[..., channels], std[..., channels]
    z = (x - mean) / std
    ones = jnp.ones(z.shape[:-2] + (1,), z.dtype)
    return jnp.concatenate([z[..., -1, :], z[..., -recent:, :].mean(-2), ones], -1)


def residual(x, y, prior_w, kin, tgt_stats):
    """z-scored correction (..., T, D) of targets y to the prior extrapolation (none: prior_w is None)."""
    base = 0.0 if prior_w is None else predict(x.reshape(-1, *x.shape[-2:]), prior_w, kin).reshape(y.shape)
    return (y - base) / tgt_stats[1]


def fit(F, R, lam: float):
    """Ridge weights (F_dim, T·D) of z-scored corrections R (N, T, D) on features F (N, F_dim); the bias (last
    feature) is not penalised."""
    n, f = F.shape
    pen = lam * jnp.eye(f).at[-1, -1].set(0.0)
    return jnp.linalg.solve(F.T @ F + pen, F.T @ R.reshape(n, -1))


def _apply(Wt, x, prior_w, kin, sig_stats, tgt_stats, channels=None):
    """Raw predictions (..., T, D) of the regression Wt on raw windows x (..., W, C)."""
    T = Wt.shape[1] // tgt_stats[1].shape[-1]
    corr = (features(x, sig_stats, channels=channels) @ Wt).reshape(x.shape[:-2] + (T, -1)) * tgt_stats[1]
    base = 0.0 if prior_w is None else predict(x.reshape(-1, *x.shape[-2:]), prior_w, kin).reshape(corr.shape)
    return base + corr


def _score(pred, y, tgt_stats, targets_in_rad):
    per_task, per_dim = _scores(pred, y, tgt_stats)
    out = {"test/after": per_task.mean(), "test/after_per_task": per_task}
    if targets_in_rad:
        out["test/after_rmse_deg"] = rmse_deg(per_dim.mean(0), tgt_stats[1])
    return out


def make_ridge_evaluator(ts, pools, norm, key, kin, prior, train_tasks, train_shots, train_norm, *, k_shot: int,
                         windows_per_shot: int, targets_in_rad: bool = True, tune_key=None,
                         channels=None) -> Callable:
    """() -> {"pooled": dict, "calibration": dict}, each keyed like `make_baseline_evaluator`'s (per-seed lists)
    plus "lambda". prior: `learners.networks.decoders.make_decoder`'s (kind, fit, offsets) or () for none; kin:
    the encoder channels it extrapolates; channels: the input channels the features are made of (None: all; the
    encoder channels alone make the regression's kinematics-only twin). Fitting and the penalty's choice use
    `train_norm` and the training tasks
    only; the test tasks' support windows only for the calibration protocol."""
    prior_w = None if not prior else jnp.asarray(weights(prior[0], np.asarray(prior[2]), prior[1]))
    kin = jnp.asarray(kin if kin is not None else [], jnp.int32)
    tune_key = jax.random.fold_in(key, 7) if tune_key is None else tune_key
    train_tasks, train_shots = np.asarray(train_tasks), np.asarray(train_shots)
    half = len(train_tasks) // 2
    sig, tgt = train_norm

    # the TaskSet is an argument of every jitted function (closed over, it would become an XLA constant)
    @jax.jit
    def pooled_fit(ts, tasks, key, lam):
        ep = ts.sample_episode(key, tasks, tasks.shape[0], 1, 16, jnp.asarray(train_shots))
        x = jnp.concatenate([ep.support_x, ep.query_x], 1).reshape(-1, ts.window, ts.signals.shape[-1])
        y = jnp.concatenate([ep.support_y, ep.query_y], 1).reshape(-1, *ep.query_y.shape[-2:])
        return fit(features(x, sig, channels=channels), residual(x, y, prior_w, kin, tgt), lam)

    @jax.jit
    def pooled_val(ts, Wt, tasks, key):
        ep = ts.sample_episode(key, tasks, tasks.shape[0], 1, 16, jnp.asarray(train_shots))
        pred = _apply(Wt, ep.query_x, prior_w, kin, sig, tgt, channels)
        return _scores(pred, ep.query_y, tgt)[0].mean()

    def calibrated_predict(ep, lam, sig, tgt):
        def one(sx, sy, qx, qy):
            Wt = fit(features(sx, sig, channels=channels), residual(sx, sy, prior_w, kin, tgt), lam)
            return _apply(Wt, qx, prior_w, kin, sig, tgt, channels)

        return jax.vmap(one)(ep.support_x, ep.support_y, ep.query_x, ep.query_y)

    @jax.jit
    def calib_val(ts, tasks, key, lam):
        ep = ts.sample_episode(key, tasks, tasks.shape[0], k_shot, windows_per_shot, jnp.asarray(train_shots))
        return _scores(calibrated_predict(ep, lam, sig, tgt), ep.query_y, tgt)[0].mean()

    k1, k2, k3 = jax.random.split(tune_key, 3)
    a, b = jnp.asarray(train_tasks[:half]), jnp.asarray(train_tasks[half:])
    pooled_lam = min(LAMBDAS, key=lambda lam: float(pooled_val(ts, pooled_fit(ts, a, k1, lam), b, k2)))
    calib_lam = min(LAMBDAS, key=lambda lam: float(calib_val(ts, jnp.asarray(train_tasks), k3, lam)))
    W_pooled = pooled_fit(ts, jnp.asarray(train_tasks), k1, pooled_lam)

    def one_seed(test_tasks, test_shots, norm, ts):
        ep = ts.sample_episode(key, test_tasks, test_tasks.shape[0], k_shot, windows_per_shot, test_shots)
        pooled = _apply(W_pooled, ep.query_x, prior_w, kin, sig, tgt, channels)
        calib = calibrated_predict(ep, calib_lam, norm[0], norm[1])
        return _score(pooled, ep.query_y, norm[1], targets_in_rad), _score(calib, ep.query_y, norm[1],
                                                                            targets_in_rad)

    f = jax.jit(jax.vmap(one_seed, in_axes=(0, 0, 0, None)))

    def evaluate() -> dict:
        p, c = f(pools["test_tasks"], pools["test_shots"], norm, ts)
        as_lists = lambda r: {k: np.asarray(v).tolist() for k, v in r.items()}  # noqa: E731
        return {"pooled": as_lists(p) | {"lambda": pooled_lam}, "calibration": as_lists(c) | {"lambda": calib_lam}}

    return evaluate
