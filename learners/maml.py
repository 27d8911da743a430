"""Model-agnostic meta-learning (MAML), vmapped over the tasks of a meta-batch.

`make_maml(config, predict, loss)` takes any network as
`predict(params, x (B, W, C)) -> (B, T, D)` and any
`loss(pred, y) -> scalar` (query MSE, the study's Eqn 8, by default) and
returns pure functions:

- `adapt(params, x, y) -> (params', inner losses (steps,))`: the inner loop,
  a `lax.scan` of optax steps on one task's support set;
- `outer_step(state, ts, train_tasks, train_shots, key) -> (state, metrics)`:
  one whole outer epoch — sample an N-way K-shot episode, adapt on every
  task's support set (`vmap`), query loss after adaptation, one `jax.grad`
  through the inner loop (second order unless `first_order`), one outer
  optax update. Jit it; `vmap` it over seeds (leading axis of `state`/`key`).
- `evaluate(params, ts, test_tasks, key) -> metrics`: the study's interleaved
  test — fine-tune on K support shots of every test task, query MSE on the
  other shots, before and after adaptation, per task.

The task set is always an argument, never closed over (closing would embed
it as a compile-time constant), and it is only used through its methods (see
`EpisodeSource`), so this module imports nothing from `tasks/`. Metrics are
named `inner/*` and `outer/*`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct


class EpisodeSource(Protocol):
    """What the meta-learners need of a task set (`tasks.taskset.TaskSet` is one, a pytree argument of the
    jitted steps).

    `sample_episode` returns an N-way K-shot episode: a flax struct with support_x (N, K·M, W, C),
    support_y (N, K·M, T, D), query_x, query_y (N, Q·M, ...), task_ids (N,) and a method
    `normalise(signal (mean, std), target (mean, std))`.
    """

    def sample_episode(self, key, task_pool, n_way: int, k_shot: int, windows_per_shot: int,
                       shot_pool=None) -> Any: ...


@dataclasses.dataclass(frozen=True)
class MAMLConfig:
    """The study's defaults: inner SGD 3e-4 × 2 steps, outer Adam 0.01, meta-batch 12, 4000 epochs.

    n_way: tasks per outer epoch (the meta-batch); k_shot: support repetitions per task (the rest of the
    task's shots are its query set); windows_per_shot: random windows drawn from each repetition.
    eval_every: epochs between the interleaved fine-tune-and-test evaluations on the test tasks.
    """

    inner_lr: float = 3e-4
    inner_steps: int = 2
    inner_optimizer: str = "sgd"  # or "adam"
    outer_lr: float = 0.01
    n_way: int = 12
    k_shot: int = 1
    windows_per_shot: int = 16
    eval_windows_per_shot: int = 32
    epochs: int = 4000
    eval_every: int = 100
    first_order: bool = False
    eval_chunk: int = 1  # test tasks adapted at once (vmapped) during evaluation

    def __post_init__(self):
        if self.inner_optimizer not in _INNER:
            raise ValueError(f"inner_optimizer must be one of {sorted(_INNER)}, got {self.inner_optimizer!r}")
        for f in ("inner_steps", "n_way", "k_shot", "windows_per_shot", "eval_windows_per_shot", "epochs", "eval_chunk",
                  "eval_every"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")


_INNER = {"sgd": optax.sgd, "adam": optax.adam}


@struct.dataclass
class MetaState:
    """Meta-parameters, outer optimiser state and the number of outer epochs done."""

    params: Any
    opt_state: Any
    epoch: jax.Array


def mse(pred, y):
    """Mean squared error over every element (z-scored target units²)."""
    return jnp.mean((pred - y) ** 2)


@dataclasses.dataclass(frozen=True)
class MAML:
    config: MAMLConfig
    predict: Callable
    loss: Callable
    inner_opt: optax.GradientTransformation
    outer_opt: optax.GradientTransformation
    episode_sharding: Any = None  # a jax Sharding of the episode's task axis (see learners.sharding)

    def init(self, params) -> MetaState:
        return MetaState(params, self.outer_opt.init(params), jnp.zeros((), jnp.int32))

    def task_loss(self, params, x, y, w=None):
        """loss(predict(params, x), y); with window weights w (B,) of 0 or 1, the mean loss of the windows of
        weight 1 (the same value for a loss that is a mean over windows, as the MSE is)."""
        pred = self.predict(params, x)
        if w is None:
            return self.loss(pred, y)
        per_window = jax.vmap(lambda p, t: self.loss(p[None], t[None]))(pred, y)
        return jnp.sum(w * per_window) / jnp.maximum(jnp.sum(w), 1.0)  # a padded task (all w 0) has loss 0

    def adapt(self, params, x, y, steps: int | None = None, w=None):
        """Inner loop on one task's support set x (B, W, C), y (B, T, D), window weights w (B,) or None:
        (adapted params, losses (steps,))."""
        chex.assert_equal_shape_prefix([x, y] if w is None else [x, y, w], 1)  # at trace time: free

        def body(carry, _):
            p, s = carry
            loss, g = jax.value_and_grad(self.task_loss)(p, x, y, w)
            if self.config.first_order:
                g = jax.lax.stop_gradient(g)
            u, s = self.inner_opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), loss

        n = steps or self.config.inner_steps
        # short loops unrolled: a rolled loop under vmap and second-order grad ran ~5x slower on CPU
        (p, _), losses = jax.lax.scan(body, (params, self.inner_opt.init(params)), None, length=n,
                                      unroll=n if n <= 8 else 1)
        return p, losses

    def meta_loss(self, params, episode, weights=None):
        """Mean query loss after adaptation over the episode's tasks, with inner/outer metrics.

        weights: None, or (support (N, Bs), query (N, Bq), task (N,)) weights of a padded episode (see
        learners.maml_grid): padding gets weight 0 and the loss is that of the unpadded episode.
        """
        sw, qw, tw = weights if weights is not None else (None, None, None)
        sx, sy, qx, qy = episode.support_x, episode.support_y, episode.query_x, episode.query_y
        chex.assert_rank([sx, sy, qx, qy], 4)  # (N, windows, W, C) and (N, windows, T, D), checked at trace time
        chex.assert_equal_shape_prefix([sx, sy], 2)
        chex.assert_equal_shape_prefix([qx, qy], 2)
        chex.assert_equal_shape_prefix([sx, qx], 1)

        def per_task(sx, sy, qx, qy, sw, qw):
            p, inner = self.adapt(params, sx, sy, w=sw)
            return self.task_loss(p, qx, qy, qw), inner

        query, inner = jax.vmap(per_task, in_axes=(0, 0, 0, 0, None if sw is None else 0, None if qw is None else 0))(
            sx, sy, qx, qy, sw, qw)
        mean = jnp.mean if tw is None else (lambda v: jnp.sum(tw * v) / jnp.sum(tw))
        metrics = {"inner/first_loss": mean(inner[:, 0]), "inner/last_loss": mean(inner[:, -1]),
                   "outer/query_loss": mean(query)}
        return mean(query), metrics

    def episode(self, ts: EpisodeSource, train_tasks, train_shots, key, norm=None):
        """The outer epoch's N-way K-shot episode drawn with `key`, normalised by `norm` if given."""
        c = self.config
        episode = ts.sample_episode(key, train_tasks, c.n_way, c.k_shot, c.windows_per_shot, train_shots)
        return episode if norm is None else episode.normalise(*norm)

    def update(self, state: MetaState, episode, weights=None):
        """One meta-gradient step on `episode` (see meta_loss for weights): (new state, metrics)."""
        grads, metrics = jax.grad(self.meta_loss, has_aux=True)(state.params, episode, weights)
        updates, opt_state = self.outer_opt.update(grads, state.opt_state, state.params)
        metrics["outer/grad_norm"] = optax.tree.norm(grads)
        return MetaState(optax.apply_updates(state.params, updates), opt_state, state.epoch + 1), metrics

    def outer_step(self, state: MetaState, ts: EpisodeSource, train_tasks, train_shots, key, norm=None):
        """One outer epoch on an episode drawn with `key`: (new state, metrics).

        norm: optional (signal (mean, std), target (mean, std)) applied to the sampled windows, so that
        seeds with different splits share one un-normalised task set.
        """
        episode = self.episode(ts, train_tasks, train_shots, key, norm)
        if self.episode_sharding is not None:  # the task axis spread over devices (learners.sharding)
            episode = jax.lax.with_sharding_constraint(episode, self.episode_sharding)
        return self.update(state, episode)

    def evaluate(self, params, ts: EpisodeSource, test_tasks, key, test_shots=None, k_shot: int | None = None,
                 norm=None):
        """Fine-tune on k_shot support shots of every test task, query loss on its other shots.

        Returns per-task arrays (n_test,): `before` and `after` query loss, and `before_per_dim`,
        `after_per_dim` (n_test, D): query MSE per output dimension.
        """
        c = self.config
        k = k_shot or c.k_shot
        ep = ts.sample_episode(key, test_tasks, len(test_tasks), k, c.eval_windows_per_shot, test_shots)
        ep = ep if norm is None else ep.normalise(*norm)

        def per_task(sx, sy, qx, qy):
            p, _ = self.adapt(params, sx, sy)
            pred0, pred1 = self.predict(params, qx), self.predict(p, qx)
            return (self.loss(pred0, qy), self.loss(pred1, qy), jnp.mean((pred0 - qy) ** 2, axis=(0, 1)),
                    jnp.mean((pred1 - qy) ** 2, axis=(0, 1)))

        # eval_chunk tasks at a time: evaluation adapts on up to K·windows per task; vmapping every test
        # task at once can exhaust memory for the recurrent decoders, and was slower on CPU
        before, after, dim0, dim1 = jax.lax.map(lambda a: per_task(*a), (ep.support_x, ep.support_y, ep.query_x,
                                                                         ep.query_y), batch_size=self.config.eval_chunk)
        return {"before": before, "after": after, "before_per_dim": dim0, "after_per_dim": dim1,
                "task_ids": ep.task_ids}


def make_maml(config: MAMLConfig, predict: Callable, loss: Callable = mse,
              inner_opt: optax.GradientTransformation | None = None,
              outer_opt: optax.GradientTransformation | None = None) -> MAML:
    """MAML for any `predict(params, x (B, W, C)) -> (B, T, D)` and `loss(pred, y) -> scalar`.

    inner_opt defaults to the config's inner optimiser (SGD or Adam at inner_lr); outer_opt to Adam at outer_lr
    (`outer_adam(config)`).
    """
    inner_opt = inner_opt or _INNER[config.inner_optimizer](config.inner_lr)
    outer_opt = outer_opt or outer_adam(config)
    return MAML(config, predict, loss, inner_opt, outer_opt)


OUTER_DECAYS = ("constant", "cosine")


def outer_adam(config: MAMLConfig, decay: str = "constant") -> optax.GradientTransformation:
    """The outer optimiser: Adam at config.outer_lr, constant (the study's) or, with decay="cosine", cosine-decayed
    to a tenth of it over config.epochs outer epochs."""
    if decay == "constant":
        return optax.adam(config.outer_lr)
    if decay == "cosine":
        return optax.adam(optax.cosine_decay_schedule(config.outer_lr, config.epochs, alpha=0.1))
    raise ValueError(f"outer learning-rate decay must be one of {', '.join(OUTER_DECAYS)}, got {decay!r}")


def decoder_predict(decoder) -> Callable:
    """`predict(params, x (B, W, C)) -> (B, T, D)` for a decoder of learners.networks.decoders."""
    return lambda params, x: jax.vmap(lambda w: decoder.apply(params, w))(x)


def rmse_deg(per_dim_mse, target_std_rad):
    """Joint-angle RMSE in degrees from per-joint MSE in z-scored units (..., D) and the targets' std (D,) in rad."""
    return jnp.rad2deg(jnp.sqrt(jnp.mean(per_dim_mse * jnp.asarray(target_std_rad) ** 2, axis=-1)))
