"""Train a motor-imagery decoder on every fold of a protocol: folds `vmap`ped on an accelerator (one
program for all folds), one after another on CPU; on CPU one jitted call per minibatch (XLA:CPU runs
convolutions inside a `lax.scan` ~6× slower than the same step called from the host, measured here), on an
accelerator the CNN-LSTM's epoch as one `lax.scan` (`epoch_mode`, see `epoch_mode_default`); best-on-validation
parameters kept.

`fit(decoder_name, x, y, stacked, config, key)` — x (N, C, W) filtered trials (µV), y (N,) classes,
`stacked` from `tasks.eeg_splits.stack` — standardises each fold with its own training trials' per-channel
statistics, trains with Adam or RAdam under cosine annealing (optax), evaluates on the validation trials
after every epoch, and keeps the parameters of the epoch with the best validation accuracy (ties: lower
validation loss). With `checkpoint_dir` the whole state is saved every `checkpoint_every` epochs and a
rerun resumes from it. Returns a `Fitted` with the best variables per fold (leading axis F) and the
training curves (F, epochs) of train/validation loss and accuracy. `adjacency` is the montage's electrode graph
(C, C) that ASTGCN needs (`tasks.eeg.adjacency()`; ignored by the other decoders); the `Fitted` keeps it.
"""

from __future__ import annotations

import dataclasses
import functools
import pathlib

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from learners.checkpoint import Checkpointer
from learners.networks.eeg_decoders import make_decoder, max_norm

CURVES = ("train_loss", "train_acc", "val_loss", "val_acc")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    optimizer: str = "adam"  # "adam" | "radam"
    lr: float = 1e-3
    epochs: int = 300
    batch: int = 64
    hparams: tuple = ()  # decoder keyword overrides, e.g. (("dropout", 0.25),)

    def __post_init__(self):
        if self.optimizer not in ("adam", "radam"):
            raise ValueError(f"optimizer must be 'adam' or 'radam', got {self.optimizer!r}")
        if self.epochs < 1 or self.batch < 1 or not self.lr > 0:
            raise ValueError(f"epochs, batch and lr must be positive, got {self.epochs}, {self.batch}, {self.lr}")


@dataclasses.dataclass
class Fitted:
    name: str
    variables: dict  # {"params", "batch_stats"}, leading fold axis
    mean: np.ndarray  # (F, C) training statistics per fold
    std: np.ndarray
    curves: dict  # name -> (F, epochs)
    best_epoch: np.ndarray  # (F,)
    adjacency: np.ndarray | None = None  # (C, C) electrode graph the decoder was built with (ASTGCN), or None


def _optimizer(cfg: TrainConfig, steps: int):
    schedule = optax.cosine_decay_schedule(cfg.lr, decay_steps=steps)
    return (optax.adam if cfg.optimizer == "adam" else optax.radam)(schedule)


def fold_statistics(x: np.ndarray, stacked: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per-fold per-channel mean and SD (F, C) over that fold's training trials only."""
    means, stds = [], []
    for idx, mask in zip(stacked["train"], stacked["train_mask"], strict=True):
        xs = x[idx[mask]]
        means.append(xs.mean(axis=(0, 2)))
        stds.append(np.maximum(xs.std(axis=(0, 2)), 1e-6))
    return np.stack(means).astype(np.float32), np.stack(stds).astype(np.float32)


def _make_fns(name: str, cfg: TrainConfig, n_classes: int, steps_per_epoch: int, compiler_options=None,
              adjacency=None):
    """Jitted functions over a stack of k folds (leading axis k on every per-fold argument)."""
    model = make_decoder(name, n_classes, adjacency=adjacency, **dict(cfg.hparams))
    tx = _optimizer(cfg, cfg.epochs * steps_per_epoch)

    def init(key, x0):
        variables = model.init({"params": key, "dropout": key}, x0[None], train=False)
        return {"params": variables["params"], "batch_stats": variables.get("batch_stats", {}),
                "opt": tx.init(variables["params"])}

    def batch_loss(params, stats, xb, yb, wb, key):
        logits, upd = model.apply({"params": params, "batch_stats": stats}, xb, train=True,
                                  rngs={"dropout": key}, mutable=["batch_stats"])
        ce = optax.softmax_cross_entropy_with_integer_labels(logits, yb)
        loss = jnp.sum(ce * wb) / jnp.maximum(wb.sum(), 1.0)
        return loss, (upd["batch_stats"], jnp.sum((jnp.argmax(logits, -1) == yb) * wb))

    def train_step(s, x, y, bi, bm, mean, std, key):
        """One fold, one minibatch of trial indices bi (B,) with weights bm (B,)."""
        xb = (x[bi] - mean[:, None]) / std[:, None]
        (loss, (stats, correct)), g = jax.value_and_grad(batch_loss, has_aux=True)(
            s["params"], s["batch_stats"], xb, y[bi], bm, key)
        upd, opt = tx.update(g, s["opt"], s["params"])
        params = max_norm(name, optax.apply_updates(s["params"], upd))
        return {"params": params, "batch_stats": stats, "opt": opt}, loss * bm.sum(), correct

    def logits(variables, x, bi, mean, std):
        return model.apply(variables, (x[bi] - mean[:, None]) / std[:, None], train=False)

    step = jax.vmap(train_step, in_axes=(0, None, None, 0, 0, 0, 0, 0))

    def epoch(s, x, y, bis, bms, mean, std, keys):
        """All minibatches of an epoch as one `lax.scan`: bis, bms (steps, k, B), keys (steps, k, ...)."""
        def body(s, batch):
            s, loss, correct = step(s, x, y, *batch[:2], mean, std, batch[2])
            return s, (loss, correct)
        return jax.lax.scan(body, s, (bis, bms, keys))

    jit = functools.partial(jax.jit, compiler_options=compiler_options)
    return init, jit(step), jit(epoch), jit(jax.vmap(logits, in_axes=(0, None, 0, 0, 0)))


def _variables(state):
    return {"params": state["params"], "batch_stats": state["batch_stats"]}


def _eval_logits(logits_fn, variables, x, idx, mean, std, batch):
    """Eval-mode logits (k, n, K) for trial indices idx (k, n), in chunks of `batch`."""
    out = [logits_fn(variables, x, jnp.asarray(idx[:, i:i + batch]), mean, std) for i in range(0, idx.shape[1], batch)]
    return np.concatenate([np.asarray(o) for o in out], axis=1)


def _xent(logits, y):
    z = logits - logits.max(-1, keepdims=True)
    return np.log(np.exp(z).sum(-1)) - np.take_along_axis(z, y[..., None], -1)[..., 0]


def _where_folds(mask: np.ndarray, new, old):
    """Per fold (leading axis), `new` where mask else `old`."""
    m = jnp.asarray(mask)
    return jax.tree.map(lambda a, b: jnp.where(m.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), new, old)


def _fit_stack(name, x, y, st, mean, std, config, key, n_classes, ckpt, progress, label, epoch_mode,
               compiler_options, adjacency):
    """Train the folds of `st` (leading axis k) together; returns (best variables, curves (epochs, 4, k),
    best epochs (k,))."""
    k, n_train = st["train"].shape
    steps = n_train // config.batch
    init, train_step, train_epoch, logits_fn = _make_fns(name, config, n_classes, steps, compiler_options, adjacency)
    k_init, k_train = jax.random.split(key)
    state = jax.jit(jax.vmap(init, in_axes=(0, None)))(jax.random.split(k_init, k), x[0])  # one program, not op by op
    carry = {"state": state, "best": _variables(state), "best_score": np.full(k, -np.inf),
             "best_epoch": np.zeros(k, np.int32)}
    history, start = [], 0
    if ckpt is not None and ckpt.latest() is not None:
        start, carry, records, _ = ckpt.restore(carry)
        history = [r["curves"] for r in records]
    mean, std = jnp.asarray(mean), jnp.asarray(std)
    y_np = np.asarray(y)
    bar = tqdm(range(start, config.epochs), desc=label, initial=start, total=config.epochs, disable=not progress,
               leave=False)
    for e in bar:
        rng = np.random.default_rng(np.asarray(jax.random.key_data(jax.random.fold_in(k_train, e))))
        perm = np.stack([rng.permutation(n_train) for _ in range(k)])
        idx = np.take_along_axis(st["train"], perm, 1).reshape(k, steps, config.batch)
        w = np.take_along_axis(st["train_mask"], perm, 1).reshape(k, steps, config.batch).astype(np.float32)
        keys = jax.random.split(jax.random.fold_in(k_train, 10**6 + e), steps * k).reshape(steps, k, -1)
        state = carry["state"]
        if epoch_mode == "scan":
            state, (losses, corrects) = train_epoch(state, x, y, jnp.asarray(idx.transpose(1, 0, 2)),
                                                    jnp.asarray(w.transpose(1, 0, 2)), mean, std, keys)
        else:
            losses, corrects = [], []
            for b in range(steps):
                state, ls, c = train_step(state, x, y, jnp.asarray(idx[:, b]), jnp.asarray(w[:, b]), mean, std,
                                          keys[b])
                losses.append(ls)  # device arrays: one host transfer per epoch, not per minibatch
                corrects.append(c)
            losses, corrects = jnp.stack(losses), jnp.stack(corrects)
        loss_sum, correct = np.asarray(losses.sum(0)), np.asarray(corrects.sum(0))
        n = np.maximum(st["train_mask"].sum(1), 1)
        variables = _variables(state)
        lg = _eval_logits(logits_fn, variables, x, st["val"], mean, std, config.batch)
        vm, yv = st["val_mask"], y_np[st["val"]]
        nv = np.maximum(vm.sum(1), 1)
        vl = (_xent(lg, yv) * vm).sum(1) / nv
        va = ((lg.argmax(-1) == yv) * vm).sum(1) / nv
        curves = np.stack([loss_sum / n, correct / n, vl, va])
        history.append(curves.tolist())
        score = va - 1e-3 * np.tanh(vl)  # accuracy first, lower loss breaks ties
        better = score > carry["best_score"]
        carry = {"state": state, "best": _where_folds(better, variables, carry["best"]),
                 "best_score": np.where(better, score, carry["best_score"]),
                 "best_epoch": np.where(better, e, carry["best_epoch"]).astype(np.int32)}
        bar.set_postfix(train_acc=f"{curves[1].mean():.2f}", val_acc=f"{va.mean():.2f}")
        if ckpt is not None and (ckpt.due(e + 1) or e + 1 == config.epochs):
            ckpt.save(e + 1, carry, [{"curves": h} for h in history], {"decoder": name, **dataclasses.asdict(config)})
    return carry["best"], np.asarray(history), carry["best_epoch"]


def fold_mode_default() -> str:
    """'vmap' on accelerators; 'loop' on CPU, where XLA runs a fold-batched (grouped) convolution and its
    batch norm ~4× slower than the folds one after another (measured on this project's 2-core CPU)."""
    return "loop" if jax.default_backend() == "cpu" else "vmap"


def epoch_mode_default(name: str) -> str:
    """'scan' for the CNN-LSTM on an accelerator, 'host' otherwise. `benchmarks/eeg_train_speed.py --subjects 9`
    on one H200 (results/eeg_train_speed_h200): CNN-LSTM 1.33 s/epoch scanned vs 1.50 s from the host; EEGNet
    2.05 vs 1.85 s and 24 s more compiling; ASTGCN not timed there. On CPU: see the module docstring."""
    return "scan" if jax.default_backend() != "cpu" and name == "cnn_lstm" else "host"


def fit(name: str, x, y, stacked: dict, config: TrainConfig, key, n_classes: int = 4, fold_mode: str | None = None,
        checkpoint_dir=None, checkpoint_every: int = 25, progress: bool = True,
        epoch_mode: str | None = None, compiler_options: dict | None = None, adjacency=None) -> Fitted:
    """Train `name` on every fold of `stacked`; fold_mode 'vmap' (all folds as one program) or 'loop';
    epoch_mode 'host' (one jitted call per minibatch) or 'scan' (one per epoch). Both give the same result.
    `compiler_options` (XLA debug options, e.g. {"xla_backend_optimization_level": 3}) go to the `jax.jit` of
    the training and validation programs and override XLA_FLAGS there."""
    fold_mode = fold_mode or fold_mode_default()
    epoch_mode = epoch_mode or epoch_mode_default(name)
    if fold_mode not in ("vmap", "loop"):
        raise ValueError(f"fold_mode must be 'vmap' or 'loop', got {fold_mode!r}")
    if epoch_mode not in ("host", "scan"):
        raise ValueError(f"epoch_mode must be 'host' or 'scan', got {epoch_mode!r}")
    chex.assert_rank(x, 3)  # (trials, channels, samples)
    chex.assert_shape(y, (x.shape[0],))
    chex.assert_tree_all_finite(x)  # one pass on the host; a NaN trial would poison every fold's statistics
    x = jnp.asarray(x, jnp.float32)
    y = jnp.asarray(y, jnp.int32)
    mean, std = fold_statistics(np.asarray(x), stacked)
    n_folds = mean.shape[0]
    label = f"{name} {config.optimizer} lr={config.lr:g}"
    groups = [np.arange(n_folds)] if fold_mode == "vmap" else [np.array([i]) for i in range(n_folds)]
    parts = []
    for g in groups:
        sub = {k: v[g] for k, v in stacked.items()}
        ckpt = None
        if checkpoint_dir is not None:
            tag = "all" if fold_mode == "vmap" else f"fold{g[0]}"
            ckpt = Checkpointer(pathlib.Path(checkpoint_dir) / tag, every=checkpoint_every)
        parts.append(_fit_stack(name, x, y, sub, mean[g], std[g], config, jax.random.fold_in(key, int(g[0])),
                                n_classes, ckpt, progress, label if len(groups) == 1 else f"{label} fold {g[0]}",
                                epoch_mode, compiler_options, adjacency))
        if ckpt is not None:
            ckpt.close()
    variables = jax.tree.map(lambda *a: np.concatenate([np.asarray(b) for b in a]), *[p[0] for p in parts])
    h = np.concatenate([p[1] for p in parts], axis=2)  # (epochs, 4, F)
    return Fitted(name, variables, mean, std, {c: h[:, i, :].T for i, c in enumerate(CURVES)},
                  np.concatenate([p[2] for p in parts]), None if adjacency is None else np.asarray(adjacency))


def predict(fitted: Fitted, x, idx: np.ndarray, config: TrainConfig, n_classes: int = 4) -> np.ndarray:
    """Predicted classes (F, n) of trials idx (F, n) with each fold's best parameters."""
    logits_fn = _make_fns(fitted.name, config, n_classes, 1, adjacency=fitted.adjacency)[-1]
    lg = _eval_logits(logits_fn, fitted.variables, jnp.asarray(x, jnp.float32), np.asarray(idx),
                      jnp.asarray(fitted.mean), jnp.asarray(fitted.std), config.batch)
    return lg.argmax(-1)


def unstack(tree, i: int):
    """Fold i's slice of a fold-stacked pytree (e.g. `Fitted.variables`)."""
    return jax.tree.map(lambda a: a[i], tree)
