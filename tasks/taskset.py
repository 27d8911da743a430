"""A task set (tasks × shots of padded streams) and its jittable N-way K-shot sampler.

Every task distribution — simulated exo3 users × movements, NinaPro subjects ×
movements — is a `TaskSet`: per task and shot (repetition) one fused input
stream and its target stream, padded to a common length. Episodes gather
windows by index inside jit; no window array is ever materialised.

The learners never import this module: they take a task set as data and draw
from it through its methods (`ts.sample_episode(...)`, `episode.normalise(...)`),
so `learners/` stays independent of `tasks/` (the import contracts in
pyproject.toml).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from tasks.signals import gather_windows


@struct.dataclass
class TaskSet:
    """signals (n_tasks, n_shots, L, C); targets (n_tasks, n_shots, L, D); lengths (n_tasks, n_shots).

    window: input samples per window; horizon: future target samples after it;
    target_stride: keep every target_stride-th future sample (T = horizon // target_stride).
    task_names: one string per task.
    """

    signals: jax.Array
    targets: jax.Array
    lengths: jax.Array
    window: int = struct.field(pytree_node=False)
    horizon: int = struct.field(pytree_node=False)
    target_stride: int = struct.field(pytree_node=False, default=1)
    task_names: tuple[str, ...] = struct.field(pytree_node=False, default=())

    @property
    def n_tasks(self) -> int:
        return self.signals.shape[0]

    @property
    def n_shots(self) -> int:
        return self.signals.shape[1]

    def sample_episode(self, key, task_pool, n_way: int, k_shot: int, windows_per_shot: int,
                       shot_pool=None) -> Episode:
        """`sample_episode(key, self, ...)`: the method the learners call."""
        return sample_episode(key, self, task_pool, n_way, k_shot, windows_per_shot, shot_pool)


@struct.dataclass
class Episode:
    """A meta-batch with a leading task axis.

    support_x (N, K·M, window, C), support_y (N, K·M, T, D),
    query_x (N, Q·M, window, C), query_y (N, Q·M, T, D), task_ids (N,).
    """

    support_x: jax.Array
    support_y: jax.Array
    query_x: jax.Array
    query_y: jax.Array
    task_ids: jax.Array

    def normalise(self, sig_stats, tgt_stats) -> Episode:
        """`normalise_episode(self, sig_stats, tgt_stats)`: the method the learners call."""
        return normalise_episode(self, sig_stats, tgt_stats)


def from_streams(streams: list[list[tuple[np.ndarray, np.ndarray]]], window: int, horizon: int,
                 target_stride: int = 1, task_names: tuple[str, ...] = ()) -> TaskSet:
    """Pad `streams[task][shot] = (signal (L, C), target (L, D))` into a TaskSet."""
    n_shots = {len(s) for s in streams}
    if len(n_shots) != 1:
        raise ValueError(f"every task needs the same number of shots, got {sorted(n_shots)}")
    lengths = np.array([[len(x) for x, _ in task] for task in streams], np.int32)
    if lengths.min() < window + horizon:
        raise ValueError(f"a shot has {lengths.min()} samples, fewer than window {window} + horizon {horizon}")
    L = int(lengths.max())
    C, D = streams[0][0][0].shape[1], streams[0][0][1].shape[1]
    sig = np.zeros((len(streams), n_shots.pop(), L, C), np.float32)
    tgt = np.zeros(sig.shape[:3] + (D,), np.float32)
    for i, task in enumerate(streams):
        for j, (x, y) in enumerate(task):
            sig[i, j, : len(x)], tgt[i, j, : len(y)] = x, y
            sig[i, j, len(x):], tgt[i, j, len(y):] = x[-1], y[-1]  # edge padding, never sampled
    return TaskSet(jnp.asarray(sig), jnp.asarray(tgt), jnp.asarray(lengths), window, horizon, target_stride,
                   tuple(task_names))


def normalise(ts: TaskSet, sig_stats, tgt_stats) -> TaskSet:
    """z-score signals and targets with (mean, std) pairs computed on training data only."""
    (ms, ss), (mt, st) = sig_stats, tgt_stats
    return ts.replace(signals=(ts.signals - ms) / ss, targets=(ts.targets - mt) / st)


def normalise_episode(ep: Episode, sig_stats, tgt_stats) -> Episode:
    """z-score an episode's windows with (mean, std) pairs (C,) and (D,) from training data."""
    (ms, ss), (mt, st) = sig_stats, tgt_stats
    return ep.replace(support_x=(ep.support_x - ms) / ss, query_x=(ep.query_x - ms) / ss,
                      support_y=(ep.support_y - mt) / st, query_y=(ep.query_y - mt) / st)


def stats(ts: TaskSet, task_ids, shot_ids=None):
    """Per-channel (mean, std) of signals and targets over the valid samples of the given tasks/shots."""
    shot_ids = np.arange(ts.n_shots) if shot_ids is None else np.asarray(shot_ids)
    task_ids = np.asarray(task_ids)
    lengths = np.asarray(ts.lengths)[np.ix_(task_ids, shot_ids)]
    sig = np.asarray(ts.signals)[np.ix_(task_ids, shot_ids)]
    tgt = np.asarray(ts.targets)[np.ix_(task_ids, shot_ids)]
    mask = np.arange(sig.shape[2])[None, None, :] < lengths[..., None]
    out = []
    for a in (sig, tgt):
        v = a[mask]
        out.append((v.mean(0).astype(np.float32), np.maximum(v.std(0), 1e-6).astype(np.float32)))
    return tuple(out)


def sample_windows(ts: TaskSet, key, task, shots, m: int):
    """m random windows from each shot in `shots` (S,) of `task`: x (S·m, W, C), y (S·m, T, D)."""

    def per_shot(k, shot):
        hi = ts.lengths[task, shot] - ts.window - ts.horizon + 1
        starts = jax.random.randint(k, (m,), 0, hi)
        return gather_windows(ts.signals[task, shot], ts.targets[task, shot], starts, ts.window, ts.horizon,
                              ts.target_stride)

    x, y = jax.vmap(per_shot)(jax.random.split(key, shots.shape[0]), shots)
    return x.reshape((-1,) + x.shape[2:]), y.reshape((-1,) + y.shape[2:])


def check_episode(n_way: int, k_shot: int, n_tasks: int, n_shots: int) -> None:
    """ValueError unless pools of n_tasks tasks and n_shots shots hold an N-way K-shot episode with a query."""
    if k_shot >= n_shots:
        raise ValueError(f"k_shot={k_shot} leaves no query shot out of {n_shots}")
    if n_way > n_tasks:
        raise ValueError(f"n_way={n_way} exceeds the {n_tasks} tasks in the pool")


def sample_episode(key, ts: TaskSet, task_pool, n_way: int, k_shot: int, windows_per_shot: int,
                   shot_pool=None) -> Episode:
    """N-way K-shot episode: N tasks from `task_pool`, K support shots each, the rest of `shot_pool` as query.

    Jittable with static n_way, k_shot, windows_per_shot; pools are index arrays. Tasks (without replacement)
    and each task's shot order are uniform random permutations, window starts uniform over a shot's valid
    starts. All of it comes from one uniform draw: every separate random call costs XLA ~0.5 s of compile on
    a CPU, and per-task draws under `vmap` made this sampler take several seconds to compile in every program
    that used it (`python benchmarks/episode_compile.py`).
    """
    task_pool = jnp.asarray(task_pool)
    shot_pool = jnp.arange(ts.n_shots) if shot_pool is None else jnp.asarray(shot_pool)
    check_episode(n_way, k_shot, task_pool.shape[0], shot_pool.shape[0])
    P, S, m = task_pool.shape[0], shot_pool.shape[0], windows_per_shot
    u = jax.random.uniform(key, (P + n_way * S * (1 + m),))
    tasks = task_pool[jnp.argsort(u[:P])[:n_way]]  # (N,)
    shots = shot_pool[jnp.argsort(u[P : P + n_way * S].reshape(n_way, S), axis=1)]  # (N, S): K support, then query
    hi = (ts.lengths[tasks[:, None], shots] - ts.window - ts.horizon + 1)[..., None]  # valid starts per shot
    starts = jnp.minimum((u[P + n_way * S :].reshape(n_way, S, m) * hi).astype(jnp.int32), hi - 1)  # (N, S, m)

    def per_shot(task, shot, st):
        return gather_windows(ts.signals[task, shot], ts.targets[task, shot], st, ts.window, ts.horizon,
                              ts.target_stride)

    x, y = jax.vmap(jax.vmap(per_shot, in_axes=(None, 0, 0)))(tasks, shots, starts)  # (N, S, m, ...)
    flat = lambda a: a.reshape(n_way, -1, *a.shape[3:])  # noqa: E731
    return Episode(flat(x[:, :k_shot]), flat(y[:, :k_shot]), flat(x[:, k_shot:]), flat(y[:, k_shot:]), tasks)
