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

Adaptation options (`MAMLConfig`, each off by default): learned inner learning rates per parameter
(Meta-SGD, Li et al. 2017) or per parameter array and step (MAML++'s LSLR, Antoniou et al. 2019), MAML++'s
multi-step loss and first- to second-order annealing, head-only adaptation (ANIL, Raghu et al. 2020) and
meta-gradient clipping. With learned rates the meta-parameters are `{"net": params, "log_inner_lr": rates}`
(`MAML.init`; `MAML.network` gives the network's part); `adapt` and `evaluate` take either form (a network's
params alone are adapted at the fixed inner_lr) and `adapt` returns the adapted network's params.

The task set is always an argument, never closed over (closing would embed
it as a compile-time constant), and it is only used through its methods (see
`EpisodeSource`), so this module imports nothing from `tasks/`. Metrics are
named `inner/*` and `outer/*`.
"""

from __future__ import annotations

import dataclasses
import re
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

    The adaptation options default to the study's plain MAML.

    Attributes:
        inner_lr: inner-loop learning rate (the start of learned ones)
        inner_steps: inner-loop gradient steps
        inner_optimizer: the inner loop's optimiser, sgd or adam
        outer_lr: the outer Adam's learning rate
        n_way: tasks per outer epoch (the meta-batch)
        k_shot: support repetitions per task (the rest of the task's shots are its query set)
        windows_per_shot: random windows drawn from each repetition
        eval_windows_per_shot: windows per repetition in the evaluations
        epochs: outer epochs
        eval_every: epochs between the interleaved fine-tune-and-test evaluations on the test tasks
        first_order: first-order meta-gradients throughout
        eval_chunk: test tasks adapted at once (vmapped) during evaluation
        inner_lr_mode: fixed; per_param (Meta-SGD: one learned rate per parameter element); per_layer_step
            (MAML++'s LSLR: one learned rate per parameter array, weight and bias separately as in MAML++'s code,
            per inner step). Learned rates start at inner_lr, are meta-parameters (outer optimiser, checkpoints),
            kept as logarithms (always positive; an outer Adam step changes them by about outer_lr relatively)
            and multiply the inner optimiser's step by rate / inner_lr.
        rates_outer_lr: Adam's learning rate for the learned rates' logarithms (their own outer optimiser, beside
            the network's); None: the network's outer optimiser updates them too.
        multi_step_loss: MAML++'s multi-step loss: the outer objective weights the query loss after every inner
            step (`msl_weights`), annealed to the last step's alone over msl_epochs outer epochs (the per-step
            query losses are computed throughout: one more forward pass per inner step).
        msl_epochs: epochs over which the multi-step loss anneals to the last step (MAML++ anneals over 10 of
            its 100 epochs; 10 % of the study's 4000)
        first_order_until: first-order meta-gradients for the first N outer epochs, second order after (MAML++'s
            derivative-order annealing); 0: never (first_order decides). The switch reads the traced epoch, so
            the program is the second-order one throughout: it changes the gradient, not the cost.
        adapt_only: all, or head (ANIL: the inner loop adapts only the `head` entries; the rest still get
            meta-gradients through the adapted head).
        head: top-level parameter names (under "params" for flax variables); () picks the entry named "head",
            else the highest-numbered "Dense_<i>" (flax's last auto-named Dense), the output layer of every
            decoder in learners/networks/decoders.py.
        outer_clip: clip the meta-gradient to this global norm before the outer optimiser (None: no clipping).
    """

    inner_lr: float = 3e-4
    inner_steps: int = 2
    inner_optimizer: str = "sgd"
    outer_lr: float = 0.01
    n_way: int = 12
    k_shot: int = 1
    windows_per_shot: int = 16
    eval_windows_per_shot: int = 32
    epochs: int = 4000
    eval_every: int = 100
    first_order: bool = False
    eval_chunk: int = 1
    inner_lr_mode: str = "fixed"
    rates_outer_lr: float | None = None
    multi_step_loss: bool = False
    msl_epochs: int = 400
    first_order_until: int = 0
    adapt_only: str = "all"
    head: tuple[str, ...] = ()
    outer_clip: float | None = None

    def __post_init__(self):
        if self.inner_optimizer not in _INNER:
            raise ValueError(f"inner_optimizer must be one of {sorted(_INNER)}, got {self.inner_optimizer!r}")
        for f in ("inner_steps", "n_way", "k_shot", "windows_per_shot", "eval_windows_per_shot", "epochs", "eval_chunk",
                  "eval_every", "msl_epochs"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")
        if self.inner_lr_mode not in INNER_LR_MODES:
            raise ValueError(f"inner_lr_mode must be one of {', '.join(INNER_LR_MODES)}, got {self.inner_lr_mode!r}")
        if self.inner_lr_mode != "fixed" and not self.inner_lr > 0:
            raise ValueError(f"learned inner rates (inner_lr_mode={self.inner_lr_mode!r}) start at inner_lr, which "
                             f"must be > 0, got {self.inner_lr}")
        if self.rates_outer_lr is not None and (self.inner_lr_mode == "fixed" or not self.rates_outer_lr > 0):
            raise ValueError(f"rates_outer_lr must be None or > 0 with learned inner rates, got {self.rates_outer_lr} "
                             f"with inner_lr_mode={self.inner_lr_mode!r}")
        if self.adapt_only not in ADAPT_ONLY:
            raise ValueError(f"adapt_only must be one of {', '.join(ADAPT_ONLY)}, got {self.adapt_only!r}")
        if not isinstance(self.head, tuple) or not all(isinstance(h, str) for h in self.head):
            raise ValueError(f"head must be a tuple of parameter names, got {self.head!r}")
        if self.head and self.adapt_only != "head":
            raise ValueError(f"head={self.head} names what adapt_only='head' adapts; adapt_only is {self.adapt_only!r}")
        if self.first_order_until < 0:
            raise ValueError(f"first_order_until must be >= 0, got {self.first_order_until}")
        if self.first_order and self.first_order_until:
            raise ValueError("first_order=True is first order throughout; first_order_until switches to second "
                             "order after N epochs: set one of them")
        if self.outer_clip is not None and not self.outer_clip > 0:
            raise ValueError(f"outer_clip must be None or > 0, got {self.outer_clip}")


def _inner_adam(lr):
    """Adam for the inner loop: eps_root inside the square root keeps the second-order meta-gradient finite where a
    gradient is exactly 0 (sqrt's derivative is infinite at v = 0: a dead unit's meta-gradient would be NaN)."""
    return optax.adam(lr, eps_root=1e-16)


_INNER = {"sgd": optax.sgd, "adam": _inner_adam}
INNER_LR_MODES = ("fixed", "per_param", "per_layer_step")
ADAPT_ONLY = ("all", "head")


@struct.dataclass
class MetaState:
    """Meta-parameters, outer optimiser state and the number of outer epochs done."""

    params: Any
    opt_state: Any
    epoch: jax.Array


def mse(pred, y):
    """Mean squared error over every element (z-scored target units²)."""
    return jnp.mean((pred - y) ** 2)


def msl_weights(epoch, steps: int, msl_epochs: int):
    """MAML++'s per-step query-loss weights (steps,) at outer `epoch` (`get_per_step_loss_importance_vector`):
    1/steps each at epoch 0; the non-final ones fall by 1/(steps·msl_epochs) per epoch to a floor of 0.03/steps,
    the last one takes the rest; from msl_epochs on, the last step's loss alone. They sum to 1 at every epoch."""
    e = jnp.asarray(epoch, jnp.float32)
    decay, floor = 1.0 / steps / msl_epochs, 0.03 / steps
    early = jnp.full(steps - 1, jnp.maximum(1.0 / steps - e * decay, floor))
    last = jnp.minimum(1.0 / steps + e * (steps - 1) * decay, 1.0 - (steps - 1) * floor)
    return jnp.where(e < msl_epochs, jnp.append(early, last), jax.nn.one_hot(steps - 1, steps))


def _first_order(g, fo):
    """g with its own gradient stopped where fo (a Python bool, or a traced one switching at run time)."""
    if isinstance(fo, bool):
        return jax.lax.stop_gradient(g) if fo else g
    return jax.tree.map(lambda a: jnp.where(fo, jax.lax.stop_gradient(a), a), g)


@dataclasses.dataclass(frozen=True)
class MAML:
    config: MAMLConfig
    predict: Callable
    loss: Callable
    inner_opt: optax.GradientTransformation
    outer_opt: optax.GradientTransformation
    episode_sharding: Any = None  # a jax Sharding of the episode's task axis (see learners.sharding)

    def init(self, params) -> MetaState:
        """The outer state of a network's params (meta-parameters as `meta_params`)."""
        meta = self.meta_params(params)
        return MetaState(meta, self.outer_opt.init(meta), jnp.zeros((), jnp.int32))

    def meta_params(self, net):
        """The meta-parameters of a network's params: the params themselves, or with learned inner rates
        {"net": net, "log_inner_lr": log rates at inner_lr}, shaped like the adapted entries (`per_param`) or
        (inner_steps,) per adapted array (`per_layer_step`)."""
        c = self.config
        if c.inner_lr_mode == "fixed":
            return net
        shape = (lambda a: a.shape) if c.inner_lr_mode == "per_param" else (lambda a: (c.inner_steps,))
        rates = jax.tree.map(lambda a: jnp.full(shape(a), jnp.log(c.inner_lr), a.dtype), self.adapted_part(net))
        return {"net": net, "log_inner_lr": rates}

    @staticmethod
    def _is_meta(params) -> bool:
        return isinstance(params, dict) and set(params) == {"net", "log_inner_lr"}

    def network(self, params):
        """The network's params of meta-parameters (or of a network's params: themselves)."""
        return params["net"] if self._is_meta(params) else params

    def head_names(self, net) -> tuple[str, ...]:
        """The top-level entries adapted with adapt_only="head" (see MAMLConfig.head)."""
        root = net["params"] if isinstance(net, dict) and isinstance(net.get("params"), dict) else net
        names = self.config.head
        if not names:
            dense = sorted((k for k in root if re.fullmatch(r"Dense_\d+", k)), key=lambda k: int(k[6:]))
            names = ("head",) if "head" in root else dense[-1:]
        missing = [n for n in names if n not in root]
        if not names or missing:
            raise ValueError(f"adapt_only='head': no head entry {missing or ''} among the top-level parameters "
                             f"{sorted(root)}; name them in MAMLConfig.head")
        return tuple(names)

    def adapted_part(self, net):
        """What the inner loop adapts: net itself, or with adapt_only="head" the dict of its head entries."""
        if self.config.adapt_only == "all":
            return net
        root = net["params"] if isinstance(net.get("params"), dict) else net
        return {k: root[k] for k in self.head_names(net)}

    def _merge(self, net, part):
        """net with its adapted part replaced by `part`."""
        if self.config.adapt_only == "all":
            return part
        if isinstance(net.get("params"), dict):
            return net | {"params": net["params"] | part}
        return net | part

    def task_loss(self, params, x, y, w=None):
        """loss(predict(params, x), y); with window weights w (B,) of 0 or 1, the mean loss of the windows of
        weight 1 (the same value for a loss that is a mean over windows, as the MSE is)."""
        pred = self.predict(params, x)
        if w is None:
            return self.loss(pred, y)
        per_window = jax.vmap(lambda p, t: self.loss(p[None], t[None]))(pred, y)
        return jnp.sum(w * per_window) / jnp.maximum(jnp.sum(w), 1.0)  # a padded task (all w 0) has loss 0

    def _inner(self, params, x, y, w, steps, first_order, query=None):
        """The inner loop: (adapted network params, support losses (steps,), query losses after each step
        (steps,) or None). query: None or (x, y, w) of the task's query set (the multi-step loss)."""
        c = self.config
        net, log_lr = (params["net"], params["log_inner_lr"]) if self._is_meta(params) else (params, None)
        n = steps or c.inner_steps
        if log_lr is not None and c.inner_lr_mode == "per_layer_step" and n > c.inner_steps:
            raise ValueError(f"per_layer_step rates exist for {c.inner_steps} inner steps, not {n}")

        def body(carry, i):
            a, s = carry
            loss, g = jax.value_and_grad(lambda a: self.task_loss(self._merge(net, a), x, y, w))(a)
            u, s = self.inner_opt.update(_first_order(g, first_order), s, a)
            if log_lr is not None:  # learned rates, relative to the optimiser's own inner_lr
                rate = (lambda r: r) if c.inner_lr_mode == "per_param" else (lambda r: r[i])
                u = jax.tree.map(lambda u, r: u * jnp.exp(rate(r)) / c.inner_lr, u, log_lr)
            a = optax.apply_updates(a, u)
            q = None if query is None else self.task_loss(self._merge(net, a), *query)
            return (a, s), (loss, q)

        a0 = self.adapted_part(net)
        # short loops unrolled: a rolled loop under vmap and second-order grad ran ~5x slower on CPU
        (a, _), (losses, q) = jax.lax.scan(body, (a0, self.inner_opt.init(a0)), jnp.arange(n),
                                           unroll=n if n <= 8 else 1)
        return self._merge(net, a), losses, q

    def adapt(self, params, x, y, steps: int | None = None, w=None):
        """Inner loop on one task's support set x (B, W, C), y (B, T, D), window weights w (B,) or None:
        (adapted network params, losses (steps,)). params: meta-parameters (learned rates used), or a network's
        params (adapted at the fixed inner_lr, as a pooled model is fine-tuned)."""
        chex.assert_equal_shape_prefix([x, y] if w is None else [x, y, w], 1)  # at trace time: free
        p, losses, _ = self._inner(params, x, y, w, steps, self.config.first_order)
        return p, losses

    def meta_loss(self, params, episode, weights=None, epoch=0):
        """Outer objective over the episode's tasks at outer `epoch` (which the MSL weights and first_order_until
        read): the mean query loss after adaptation (with multi_step_loss, MSL-weighted over the inner steps),
        with inner/outer metrics; outer/query_loss is always the query loss after the last step.

        weights: None, or (support (N, Bs), query (N, Bq), task (N,)) weights of a padded episode (see
        learners.maml_grid): padding gets weight 0 and the loss is that of the unpadded episode.
        """
        c = self.config
        sw, qw, tw = weights if weights is not None else (None, None, None)
        sx, sy, qx, qy = episode.support_x, episode.support_y, episode.query_x, episode.query_y
        chex.assert_rank([sx, sy, qx, qy], 4)  # (N, windows, W, C) and (N, windows, T, D), checked at trace time
        chex.assert_equal_shape_prefix([sx, sy], 2)
        chex.assert_equal_shape_prefix([qx, qy], 2)
        chex.assert_equal_shape_prefix([sx, qx], 1)
        fo = c.first_order or (epoch < c.first_order_until if c.first_order_until else False)

        def per_task(sx, sy, qx, qy, sw, qw):
            p, inner, q = self._inner(params, sx, sy, sw, None, fo, (qx, qy, qw) if c.multi_step_loss else None)
            return (q[-1] if c.multi_step_loss else self.task_loss(p, qx, qy, qw)), inner, q

        query, inner, steps = jax.vmap(per_task, in_axes=(0, 0, 0, 0, None if sw is None else 0,
                                                          None if qw is None else 0))(sx, sy, qx, qy, sw, qw)
        mean = jnp.mean if tw is None else (lambda v: jnp.sum(tw * v) / jnp.sum(tw))
        metrics = {"inner/first_loss": mean(inner[:, 0]), "inner/last_loss": mean(inner[:, -1]),
                   "outer/query_loss": mean(query)}
        if self._is_meta(params):
            metrics["inner/lr_mean"] = jnp.mean(jnp.concatenate([jnp.exp(r).ravel() for r in
                                                                 jax.tree.leaves(params["log_inner_lr"])]))
        if not c.multi_step_loss:
            return mean(query), metrics
        per_step = jax.vmap(mean, in_axes=1)(steps)  # (steps,): mean query loss after each inner step
        objective = jnp.sum(msl_weights(epoch, c.inner_steps, c.msl_epochs) * per_step)
        return objective, metrics | {"outer/msl_loss": objective}

    def episode(self, ts: EpisodeSource, train_tasks, train_shots, key, norm=None):
        """The outer epoch's N-way K-shot episode drawn with `key`, normalised by `norm` if given."""
        c = self.config
        episode = ts.sample_episode(key, train_tasks, c.n_way, c.k_shot, c.windows_per_shot, train_shots)
        return episode if norm is None else episode.normalise(*norm)

    def update(self, state: MetaState, episode, weights=None):
        """One meta-gradient step on `episode` (see meta_loss for weights): (new state, metrics);
        outer/grad_norm is the meta-gradient's global norm before any clipping."""
        grads, metrics = jax.grad(self.meta_loss, has_aux=True)(state.params, episode, weights, state.epoch)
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
        """Fine-tune on k_shot support shots of every test task, query loss on its other shots; params as `adapt`'s.

        Returns per-task arrays (n_test,): `before` and `after` query loss, and `before_per_dim`,
        `after_per_dim` (n_test, D): query MSE per output dimension.
        """
        c = self.config
        k = k_shot or c.k_shot
        ep = ts.sample_episode(key, test_tasks, len(test_tasks), k, c.eval_windows_per_shot, test_shots)
        ep = ep if norm is None else ep.normalise(*norm)

        def per_task(sx, sy, qx, qy):
            p, _ = self.adapt(params, sx, sy)
            pred0, pred1 = self.predict(self.network(params), qx), self.predict(p, qx)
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
    (`outer_adam(config)`), for the learned inner rates too unless config.rates_outer_lr gives them their own Adam;
    the meta-gradient's global norm is clipped to config.outer_clip first when set.
    """
    inner_opt = inner_opt or _INNER[config.inner_optimizer](config.inner_lr)
    outer_opt = outer_opt or outer_adam(config)
    if config.rates_outer_lr is not None:
        outer_opt = optax.multi_transform({"net": outer_opt, "rates": optax.adam(config.rates_outer_lr)},
                                          lambda p: {k: jax.tree.map(lambda _, k=k: "net" if k == "net" else "rates",
                                                                     v) for k, v in p.items()})
    if config.outer_clip is not None:
        outer_opt = optax.chain(optax.clip_by_global_norm(config.outer_clip), outer_opt)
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
