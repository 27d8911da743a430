"""The trivial predictors every myoelectric result is set beside: extrapolate the window's own encoder channels.

- hold: the last encoder reading, held over the horizon;
- velocity: a least-squares line through the last `fit` samples, extrapolated (constant velocity);
- acceleration: a least-squares parabola through them (constant acceleration).

Each is a constant linear map of the last `fit` samples: weights (T, fit) with prediction = weights @ q[-fit:].
The fit length is the baseline's one hyper-parameter; `tune_fit` picks it on training windows only.
Scored like the learners (`make_baseline_evaluator` mirrors `learners.meta_train.make_evaluator`): the same
episode key gives the same query windows, and the errors are in the same z-scored units.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from learners.maml import rmse_deg

KINDS = ("hold", "velocity", "acceleration")
FIT_SAMPLES = (8, 16, 32, 64, 128)  # candidate fit lengths (EMG samples: 4 to 66 ms at 1925 Hz)


def weights(kind: str, offsets, fit: int) -> np.ndarray:
    """(T, fit) weights mapping the last `fit` samples (oldest first) to the values `offsets` (T,) samples after
    the last one."""
    offsets = np.asarray(offsets, np.float64)
    if kind == "hold":
        w = np.zeros((len(offsets), fit))
        w[:, -1] = 1.0
        return w.astype(np.float32)
    deg = {"velocity": 1, "acceleration": 2}.get(kind)
    if deg is None:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if fit <= deg:
        raise ValueError(f"a degree-{deg} fit needs more than {deg} samples, got fit={fit}")
    t = np.arange(-fit + 1, 1, dtype=np.float64)
    return (np.vander(offsets, deg + 1) @ np.linalg.pinv(np.vander(t, deg + 1))).astype(np.float32)


def predict(x, w, channels):
    """Raw windows x (B, W, C) → raw predictions (B, T, D) of the channels `channels` (D,) with weights w."""
    fit = w.shape[1]
    return jnp.einsum("tf,bfd->btd", w, x[:, -fit:, :][:, :, jnp.asarray(channels)])


def _scores(pred, y, tgt_stats):
    """z-scored MSE per task (N,) and per task and output dim (N, D) of raw pred, y (N, B, T, D)."""
    mt, st = tgt_stats
    e = ((pred - mt) / st - (y - mt) / st) ** 2
    return e.mean(axis=(1, 2, 3)), e.mean(axis=(1, 2))


def make_baseline_evaluator(ts, pools, norm, key, channels, offsets, *, k_shot: int, windows_per_shot: int,
                            targets_in_rad: bool = True) -> Callable:
    """(kind, fit) -> dict of per-seed lists, keyed like `make_evaluator`'s "after" entries: test/after,
    test/after_rmse_deg (with targets in rad), test/after_per_task. Query windows are those `MAML.evaluate`
    scores with the same key, k_shot and windows_per_shot (the support shots are not used)."""

    def one(w, test_tasks, test_shots, norm, ts, key):
        ep = ts.sample_episode(key, test_tasks, test_tasks.shape[0], k_shot, windows_per_shot, test_shots)
        pred = jax.vmap(lambda x: predict(x, w, channels))(ep.query_x)
        per_task, per_dim = _scores(pred, ep.query_y, norm[1])
        out = {"test/after": per_task.mean(), "test/after_per_task": per_task}
        if targets_in_rad:
            out["test/after_rmse_deg"] = rmse_deg(per_dim.mean(0), norm[1][1])
        return out

    f = jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0, None, None)))

    def evaluate(kind: str, fit: int) -> dict:
        w = jnp.asarray(weights(kind, offsets, fit))
        r = f(w, pools["test_tasks"], pools["test_shots"], norm, ts, key)
        return {k: np.asarray(v).tolist() for k, v in r.items()}

    return evaluate


def tune_fit(ts, train_tasks, train_shots, norm, key, channels, offsets, kind: str, *, windows_per_shot: int = 8,
             candidates=FIT_SAMPLES) -> int:
    """The fit length (from `candidates` no longer than the window) with the lowest z-scored MSE on windows of the
    training tasks."""
    return best_fit(ts, train_tasks, train_shots, norm, key, channels, offsets, kind,
                    windows_per_shot=windows_per_shot, candidates=candidates)[0]


def best_fit(ts, train_tasks, train_shots, norm, key, channels, offsets, kind: str, *, windows_per_shot: int = 8,
             candidates=FIT_SAMPLES) -> tuple[int, float]:
    """(fit length, its z-scored MSE on windows of the training tasks), as `tune_fit` picks it."""
    candidates = [1] if kind == "hold" else candidates
    candidates = [c for c in candidates if c <= ts.window] or [ts.window]  # a fit cannot reach before the window
    ep = ts.sample_episode(key, jnp.asarray(train_tasks), len(train_tasks), 1, windows_per_shot,
                           jnp.asarray(train_shots))
    x = jnp.concatenate([ep.support_x, ep.query_x], 1)
    y = jnp.concatenate([ep.support_y, ep.query_y], 1)
    losses = []
    for fit in candidates:
        w = jnp.asarray(weights(kind, offsets, fit))
        pred = jax.vmap(lambda xx, w=w: predict(xx, w, channels))(x)
        losses.append(float(_scores(pred, y, norm[1])[0].mean()))
    i = int(np.argmin(losses))
    return int(candidates[i]), losses[i]


def target_offsets(ts) -> np.ndarray:
    """(T,) EMG samples from a window's last sample to each of its targets."""
    return np.arange(1, ts.horizon // ts.target_stride + 1) * ts.target_stride


def score_all(ts, pools, norm, key, channels, train_tasks, train_shots, train_norm, *, k_shot: int,
              windows_per_shot: int, targets_in_rad: bool = True) -> dict:
    """{kind: `make_baseline_evaluator`'s dict | {"fit_samples": fit}} for every kind of KINDS, each with its fit
    length tuned (`tune_fit`, `train_norm`) on the training tasks; the evaluator uses fold_in(key, 2), the tuning
    fold_in(key, 4)."""
    offsets = target_offsets(ts)
    evaluate = make_baseline_evaluator(ts, pools, norm, jax.random.fold_in(key, 2), channels, offsets, k_shot=k_shot,
                                       windows_per_shot=windows_per_shot, targets_in_rad=targets_in_rad)
    out = {}
    for kind in KINDS:
        fit = tune_fit(ts, train_tasks, train_shots, train_norm, jax.random.fold_in(key, 4), channels, offsets, kind)
        out[kind] = evaluate(kind, fit) | {"fit_samples": fit}
    return out
