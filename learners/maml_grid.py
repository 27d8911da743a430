"""Several N-way × K-shot MAML configurations of one network, trained as one vmapped program.

A Table I sweep is latency-bound on a GPU: every configuration's second-order meta-gradient runs the
recurrent decoders' scan over every sample of the window with at most 10 tasks × 5 seeds of work per
step. `GridMAML` draws each configuration's episode exactly as that configuration's own
`MAML.outer_step` would, pads the episodes to the largest task and window counts, gives the padding
weight 0 (`MAML.meta_loss`), and vmaps the meta-update over the configurations, so C configurations
share every step of that scan. A configuration trained in a grid follows its standalone run up to
floating-point rounding (tested), provided the loss is a mean over windows (as the MSE is).

State, metrics and parameters carry a leading configuration axis C; `meta_train.train` vmaps seeds
on top, so its arrays are (S, C, ...).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from learners.maml import MAML, EpisodeSource, MetaState


@dataclasses.dataclass(frozen=True)
class GridMAML:
    base: MAML
    shapes: tuple[tuple[int, int], ...]  # (n_way, k_shot) of each configuration

    def __post_init__(self):
        if not self.shapes:
            raise ValueError("GridMAML needs at least one (n_way, k_shot) configuration")

    @property
    def members(self) -> tuple[MAML, ...]:
        """The standalone MAML of each configuration."""
        return tuple(dataclasses.replace(self.base, config=dataclasses.replace(self.base.config, n_way=n, k_shot=k))
                     for n, k in self.shapes)

    def init(self, params) -> MetaState:
        """Every configuration starts from the same `params` (as its standalone run with this seed would)."""
        state = self.base.init(params)
        return jax.tree.map(lambda a: jnp.broadcast_to(a, (len(self.shapes),) + a.shape), state)

    def padded_episode(self, ts: EpisodeSource, train_tasks, train_shots, key, norm=None):
        """(episode with leading C, weights (support (C, N, Bs), query (C, N, Bq), task (C, N)))."""
        eps = [m.episode(ts, train_tasks, train_shots, key, norm) for m in self.members]
        n = max(e.support_x.shape[0] for e in eps)
        bs = max(e.support_x.shape[1] for e in eps)
        bq = max(e.query_x.shape[1] for e in eps)

        def pad(a, b=None):
            widths = [(0, n - a.shape[0])] + ([(0, b - a.shape[1])] if b is not None else [])
            return jnp.pad(a, widths + [(0, 0)] * (a.ndim - len(widths)))

        ones = lambda *shape: jnp.ones(shape, jnp.float32)  # noqa: E731
        stacked = eps[0].replace(**{f: jnp.stack([pad(getattr(e, f), b) for e in eps])
                                    for f, b in (("support_x", bs), ("support_y", bs), ("query_x", bq),
                                                 ("query_y", bq), ("task_ids", None))})
        weights = (jnp.stack([pad(ones(*e.support_x.shape[:2]), bs) for e in eps]),
                   jnp.stack([pad(ones(*e.query_x.shape[:2]), bq) for e in eps]),
                   jnp.stack([pad(ones(e.support_x.shape[0])) for e in eps]))
        return stacked, weights

    def outer_step(self, state: MetaState, ts: EpisodeSource, train_tasks, train_shots, key, norm=None):
        """One outer epoch of every configuration: (state (C, ...), metrics (C,))."""
        episode, weights = self.padded_episode(ts, train_tasks, train_shots, key, norm)
        return jax.vmap(self.base.update)(state, episode, weights)
