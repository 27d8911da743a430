"""Train the gait-phase LSTM as the thesis did: Adam at 1e-3, batch 40, 80/20 train/validation split, the
learning rate divided by 5 when validation accuracy stalls, down to 1e-4 (optax.contrib.reduce_on_plateau
fed 1 − validation accuracy once per epoch), best-on-validation parameters kept.

The validation set is the last 20 % of the training windows in time order (as Keras's `validation_split`
takes the tail): neighbouring windows overlap by 39 of 40 samples, so a random split would put
near-copies of validation windows into training. One epoch — a shuffled pass over the training windows in
minibatches — is one jitted `lax.scan`.

`fit(x, y, config, key)`: x (N, W, F) rescaled windows, y (N,) classes in {0, 1} → `Fitted` with the best
parameters and the per-epoch curves. `predict(fitted, x)` → (N,) classes; `logits_fn(fitted)` → the pure
function (params, x) → logits that export and the benchmarks use.
"""

from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from learners.networks.gait_lstm import GaitLSTM


@dataclasses.dataclass(frozen=True)
class GaitTrainConfig:
    units: int = 54
    lr: float = 1e-3
    min_lr: float = 1e-4
    plateau_factor: float = 0.2  # "divided by 5"
    plateau_patience: int = 3  # epochs without a better validation accuracy
    batch: int = 40
    epochs: int = 30
    val_fraction: float = 0.2

    def __post_init__(self):
        if self.units < 1 or self.batch < 1 or self.epochs < 1:
            raise ValueError(f"units, batch and epochs must be positive, got {self.units}, {self.batch}, {self.epochs}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if not 0 < self.min_lr <= self.lr:
            raise ValueError(f"need 0 < min_lr <= lr, got min_lr={self.min_lr}, lr={self.lr}")


@dataclasses.dataclass
class Fitted:
    units: int
    params: dict
    curves: dict  # name -> (epochs,) train_loss, train_acc, val_acc, lr
    best_epoch: int


def _loss(model, params, x, y):
    logits = model.apply({"params": params}, x)
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, y)
    return jnp.mean(ce), jnp.mean(jnp.argmax(logits, -1) == y)


def fit(x: np.ndarray, y: np.ndarray, config: GaitTrainConfig = GaitTrainConfig(), key=None,
        progress: bool = True, desc: str = "gait LSTM") -> Fitted:
    x, y = np.asarray(x, np.float32), np.asarray(y, np.int32)
    if x.ndim != 3 or y.shape != x.shape[:1]:
        raise ValueError(f"expected windows x (N, W, F) and labels y (N,), got {x.shape} and {y.shape}")
    chex.assert_tree_all_finite(x)
    if set(np.unique(y)) - {0, 1}:
        raise ValueError(f"labels must be 0 or 1 (drop the unlabelled -1 samples first), got {np.unique(y)}")
    n_val = int(round(config.val_fraction * len(x)))
    n_train = len(x) - n_val
    n_batches = n_train // config.batch
    if n_batches < 1 or n_val < 1:
        raise ValueError(f"{len(x)} windows are too few for batch {config.batch} and a "
                         f"{config.val_fraction:.0%} validation split")
    key = jax.random.PRNGKey(0) if key is None else key
    k_init, k_data = jax.random.split(key)
    model = GaitLSTM(config.units)
    xt, yt = jnp.asarray(x[:n_train]), jnp.asarray(y[:n_train])
    xv, yv = jnp.asarray(x[n_train:]), jnp.asarray(y[n_train:])
    params = jax.jit(model.init)(k_init, xt[:1])["params"]  # one program, not op by op
    opt = optax.inject_hyperparams(optax.adam)(learning_rate=config.lr)
    plateau = optax.contrib.reduce_on_plateau(factor=config.plateau_factor, patience=config.plateau_patience,
                                              min_scale=config.min_lr / config.lr)

    @jax.jit
    def epoch(params, opt_state, k):
        idx = jax.random.permutation(k, n_train)[: n_batches * config.batch].reshape(n_batches, config.batch)

        def step(carry, b):
            p, s = carry
            (ce, acc), g = jax.value_and_grad(lambda q: _loss(model, q, xt[b], yt[b]), has_aux=True)(p)
            u, s = opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), (ce, acc)

        (params, opt_state), (ce, acc) = jax.lax.scan(step, (params, opt_state), idx)
        return params, opt_state, jnp.mean(ce), jnp.mean(acc)

    opt_state, p_state = opt.init(params), plateau.init(params)
    curves = {k: [] for k in ("train_loss", "train_acc", "val_acc", "lr")}
    best, best_acc, best_epoch = params, -1.0, 0
    bar = tqdm(range(config.epochs), desc=desc, disable=not progress, leave=False)
    for e, k in zip(bar, jax.random.split(k_data, config.epochs), strict=False):
        lr = config.lr * float(p_state.scale)
        opt_state.hyperparams["learning_rate"] = jnp.asarray(lr, jnp.float32)
        params, opt_state, ce, acc = epoch(params, opt_state, k)
        va = float(jnp.mean(_predict(model, params, xv, min(_CHUNK, n_val)) == yv))
        _, p_state = plateau.update(updates=params, state=p_state, value=1.0 - va)
        for name, v in zip(curves, (float(ce), float(acc), va, lr), strict=True):
            curves[name].append(v)
        if va > best_acc:
            best, best_acc, best_epoch = params, va, e
        bar.set_postfix(loss=f"{float(ce):.3f}", val_acc=f"{va:.3f}", lr=f"{lr:.0e}")
    return Fitted(config.units, jax.device_get(best), {k: np.asarray(v) for k, v in curves.items()}, best_epoch)


_CHUNK = 8192


@functools.partial(jax.jit, static_argnums=(0, 3))
def _predict(model, params, x, chunk: int):
    """Classes for (N, W, F) windows in chunks of `chunk` (bounded memory for long streams); jitted once per
    model, chunk and input shape."""
    n = x.shape[0]
    pad = (-n) % chunk
    xs = jnp.concatenate([x, jnp.zeros((pad, *x.shape[1:]), x.dtype)]).reshape(-1, chunk, *x.shape[1:])
    out = jax.lax.map(lambda c: jnp.argmax(model.apply({"params": params}, c), -1), xs)
    return out.reshape(-1)[:n]


def logits_fn(fitted: Fitted, dtype=jnp.float32):
    """(params, x (B, W, F)) → (B, 2) logits, pure and jittable."""
    model = GaitLSTM(fitted.units, dtype=dtype)
    return lambda params, x: model.apply({"params": params}, x)


def predict(fitted: Fitted, x: np.ndarray, chunk: int = _CHUNK) -> np.ndarray:
    x = jnp.asarray(x, jnp.float32)
    return np.asarray(_predict(GaitLSTM(fitted.units), fitted.params, x, min(chunk, max(1, x.shape[0]))))
