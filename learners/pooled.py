"""The conventional baseline: one network trained on all training tasks' windows pooled together.

Same interface as `learners.maml.MAML` (init / outer_step) so the same host loop,
checkpoints and seed vmapping drive both; each step sees exactly the windows
an outer MAML epoch sees (an N-way episode, support and query together) and
takes one Adam step on their MSE. Evaluated with `MAML.evaluate`, its
"before" loss is the standalone model on the test tasks and its "after" loss
the pooled-then-fine-tuned transfer baseline.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax

from learners.maml import EpisodeSource, MAMLConfig, MetaState, mse


@dataclasses.dataclass(frozen=True)
class Pooled:
    config: MAMLConfig
    predict: Callable
    loss: Callable
    opt: optax.GradientTransformation

    def init(self, params) -> MetaState:
        return MetaState(params, self.opt.init(params), jnp.zeros((), jnp.int32))

    def outer_step(self, state: MetaState, ts: EpisodeSource, train_tasks, train_shots, key, norm=None):
        c = self.config
        ep = ts.sample_episode(key, train_tasks, c.n_way, c.k_shot, c.windows_per_shot, train_shots)
        ep = ep if norm is None else ep.normalise(*norm)
        x = jnp.concatenate([ep.support_x, ep.query_x], 1).reshape((-1,) + ep.query_x.shape[2:])
        y = jnp.concatenate([ep.support_y, ep.query_y], 1).reshape((-1,) + ep.query_y.shape[2:])
        loss, grads = jax.value_and_grad(lambda p: self.loss(self.predict(p, x), y))(state.params)
        updates, opt_state = self.opt.update(grads, state.opt_state, state.params)
        return MetaState(optax.apply_updates(state.params, updates), opt_state, state.epoch + 1), {
            "outer/query_loss": loss, "outer/grad_norm": optax.tree.norm(grads)}


def make_pooled(config: MAMLConfig, predict: Callable, loss: Callable = mse, lr: float = 1e-3) -> Pooled:
    """Pooled training with Adam at `lr` on the episodes `config` describes."""
    return Pooled(config, predict, loss, optax.adam(lr))
