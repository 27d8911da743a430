"""The elbow exoskeleton's payload classifier: the research document's dense network over FMG features.

Dense(128, ReLU) → Dense(64, ReLU) → Dense(n_classes, softmax), categorical cross-entropy, Adam.
Parameters are a plain dict of layers [(w, b), ...] so that `learners.quantize` can turn them into int8.
`cross_validate` runs k-fold cross-validation over sessions (a band donning is never split between
training and test) and returns the per-sample accuracy per fold, the accuracy of a majority vote over each
recording (the last axis of y: every sample of one payload's movements), and the pooled confusion matrix.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax

from learners.classification_metrics import confusion

HIDDEN = (128, 64)


def init(key, n_in: int, n_classes: int, hidden=HIDDEN) -> list:
    sizes = (n_in, *hidden, n_classes)
    keys = jax.random.split(key, len(sizes) - 1)
    return [(jax.random.normal(k, (a, b)) * np.sqrt(2.0 / a), jnp.zeros(b)) for k, a, b in
            zip(keys, sizes[:-1], sizes[1:], strict=True)]


def logits(params: list, x) -> jax.Array:
    """(…, n_in) → (…, n_classes) logits."""
    for w, b in params[:-1]:
        x = jax.nn.relu(x @ w + b)
    w, b = params[-1]
    return x @ w + b


def train(key, x, y, n_classes: int, epochs: int = 40, lr: float = 1e-3, batch: int = 128) -> tuple[list, list]:
    """x (N, F) float, y (N,) int → (params, per-epoch training loss); one jitted epoch per call."""
    x, y = jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.int32)
    n_batches = x.shape[0] // batch
    if n_batches < 1:
        raise ValueError(f"need at least {batch} training samples, got {x.shape[0]}")
    k_init, k_data = jax.random.split(key)
    params = init(k_init, x.shape[1], n_classes)
    opt = optax.adam(lr)

    def loss(p, xb, yb):
        return jnp.mean(optax.softmax_cross_entropy_with_integer_labels(logits(p, xb), yb))

    @jax.jit
    def epoch(p, s, k):
        idx = jax.random.permutation(k, x.shape[0])[: n_batches * batch].reshape(n_batches, batch)

        def step(carry, b):
            p, s = carry
            ce, g = jax.value_and_grad(loss)(p, x[b], y[b])
            u, s = opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), ce

        (p, s), ces = jax.lax.scan(step, (p, s), idx)
        return p, s, jnp.mean(ces)

    s = opt.init(params)
    history = []
    for k in jax.random.split(k_data, epochs):
        params, s, ce = epoch(params, s, k)
        history.append(float(ce))
    return params, history


def predict(params: list, x) -> np.ndarray:
    return np.asarray(jnp.argmax(logits(params, jnp.asarray(x, jnp.float32)), axis=-1))


def cross_validate(key, x, y, n_classes: int, folds: int = 5, **train_kw) -> dict:
    """k-fold over sessions: x (S, …, F), y (S, …). Returns accuracy per fold, mean, and the confusion."""
    n_sessions = x.shape[0]
    if not 2 <= folds <= n_sessions:
        raise ValueError(f"folds must be between 2 and the number of sessions ({n_sessions}), got {folds}")
    parts = np.array_split(np.random.default_rng(int(jax.random.randint(key, (), 0, 2**31 - 1))).permutation(
        n_sessions), folds)
    accs, votes, conf = [], [], np.zeros((n_classes, n_classes), np.int64)
    for i, test in enumerate(parts):
        train_s = np.setdiff1d(np.arange(n_sessions), test)
        f = x.shape[-1]
        p, _ = train(jax.random.fold_in(key, i), x[train_s].reshape(-1, f), y[train_s].reshape(-1), n_classes,
                     **train_kw)
        pred = predict(p, x[test].reshape(-1, f))
        accs.append(float(np.mean(pred == y[test].reshape(-1))))
        conf += confusion(y[test].reshape(-1), pred, n_classes)
        grouped = pred.reshape(y[test].shape).reshape(-1, y.shape[-1])  # one row per recording (last axis)
        vote = np.array([np.bincount(r, minlength=n_classes).argmax() for r in grouped])
        votes.append(float(np.mean(vote == y[test].reshape(-1, y.shape[-1])[:, 0])))
    return {"fold_accuracy": accs, "accuracy": float(np.mean(accs)), "vote_accuracy": float(np.mean(votes)),
            "confusion": conf}
