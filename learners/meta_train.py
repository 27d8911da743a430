"""The host loop around a jitted, seed-vmapped learner step: evaluation, checkpoints, resume, progress.

`train(learner, params0, ts, pools, norm, keys, ...)` runs `learner.outer_step`
(MAML or the pooled baseline) for `epochs` epochs, vmapped over a leading
seed axis S of params0, pools, norm and keys, in chunks of epochs that are
one jitted call each (`chunk_step`: a `lax.fori_loop` over the epochs, the
state donated, one program for any chunk length); chunks
end at every evaluation, so evaluation, checkpoints and records fall where a
one-call-per-epoch loop puts them, with the same results (tested). Epoch e of
seed s uses `fold_in(keys[s], e)`, so a run resumed from a checkpoint gives
the same result as an uninterrupted one.

pools: dict of train_tasks (S, n_train), train_shots (S, n_shots), test_tasks (S, n_test),
test_shots (S, m); norm: ((sig mean, sig std), (tgt mean, tgt std)), each array with leading S.
"""

from __future__ import annotations

import json
from collections.abc import Callable

import chex
import jax
import jax.numpy as jnp
import numpy as np

from learners.checkpoint import Checkpointer
from learners.maml import MAML, rmse_deg
from learners.memory import check_fits


def make_evaluator(maml: MAML, ts, pools, norm, key, targets_in_rad: bool = True) -> Callable:
    """params (S, ...) -> dict of per-seed lists after fine-tuning on every test task's support shots.

    test/before, test/after: query MSE in z-scored units before / after adaptation (test/*_per_task: per
    test task); with targets in radians also test/before_rmse_deg, test/after_rmse_deg. The same test episode
    (key) at every call.
    """

    def one(params, test_tasks, test_shots, norm, ts, key):
        r = maml.evaluate(params, ts, test_tasks, key, test_shots, norm=norm)
        out = {"test/before": r["before"].mean(), "test/after": r["after"].mean(),
               "test/before_per_task": r["before"], "test/after_per_task": r["after"]}
        if targets_in_rad:
            std = norm[1][1]
            out["test/before_rmse_deg"] = rmse_deg(r["before_per_dim"].mean(0), std)
            out["test/after_rmse_deg"] = rmse_deg(r["after_per_dim"].mean(0), std)
        return out

    f = jax.jit(jax.vmap(one, in_axes=(0, 0, 0, 0, None, None)))  # the key an argument: one program for any key
    return lambda params: {k: np.asarray(v).tolist() for k, v in
                           f(params, pools["test_tasks"], pools["test_shots"], norm, ts, key).items()}


def make_grid_evaluator(grid, ts, pools, norm, key, targets_in_rad: bool = True) -> Callable:
    """`make_evaluator` for a `learners.maml_grid.GridMAML`: params (S, C, ...) -> dict of per-seed lists of
    per-configuration values (S × C), each configuration evaluated with its own K (one program per K)."""
    by_k = {}
    for m in grid.members:
        by_k.setdefault(m.config.k_shot, make_evaluator(m, ts, pools, norm, key, targets_in_rad))

    def evaluate(params):
        rs = [by_k[m.config.k_shot](jax.tree.map(lambda a, c=c: a[:, c], params)) for c, m in enumerate(grid.members)]
        return {k: [list(v) for v in zip(*(r[k] for r in rs), strict=True)] for k in rs[0]}

    return evaluate


def seed_step(learner) -> Callable:
    """One outer epoch of every seed as one jitted call:
    (state (S, ...), ts, train_tasks (S, n), train_shots (S, m), keys (S,), norm (S, ...)) -> (state, metrics)."""
    return jax.jit(jax.vmap(learner.outer_step, in_axes=(0, None, 0, 0, 0, 0)))


def chunk_step(learner) -> Callable:
    """Epochs [start, stop) of every seed as one jitted call (a `lax.fori_loop`, one program for any length):
    (state (S, ...), ts, train_tasks (S, n), train_shots (S, m), keys (S,), norm (S, ...), start, stop) ->
    (state, the sum of the epochs' metrics, in epoch order). Epoch e is `seed_step`'s epoch with keys
    `fold_in(keys, e)`; the state is donated (its buffers are reused for the new state)."""
    step = seed_step(learner)  # jitted: its trace is cached, so the metrics' shapes below do not trace it again

    def run(state, ts, train_tasks, train_shots, keys, norm, start, stop):
        def epoch_of(epoch, state):
            return step(state, ts, train_tasks, train_shots, jax.vmap(jax.random.fold_in, in_axes=(0, None))(
                keys, epoch), norm)

        def body(epoch, carry):
            state, acc = carry
            state, metrics = epoch_of(epoch, state)
            return state, jax.tree.map(jnp.add, acc, metrics)

        shapes = jax.eval_shape(epoch_of, start, state)[1]
        zeros = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
        return jax.lax.fori_loop(start, stop, body, (state, zeros))

    return jax.jit(run, donate_argnums=0)


def train(learner, params0, ts, pools, norm, keys, *, epochs: int, eval_every: int,
          evaluate: Callable | None = None, checkpointer: Checkpointer | None = None,
          description: dict | None = None, progress: Callable | None = None, mesh=None,
          chunk: int | None = None):
    """Run `epochs` outer epochs; returns (state with leading S, history: list of records).

    A record is written every `eval_every` epochs and at the end: epoch, the mean training metrics since
    the previous record (per seed), and `evaluate(params)`. With a checkpointer, a run whose directory
    holds a checkpoint of the same `description` resumes from it; a different description is an error.
    `chunk`: the most epochs per jitted call (default `eval_every`; a chunk also ends at every record).
    progress(epoch, epochs, record_or_None) is called for every epoch once the chunk holding it has run (a chunk's
    last epoch after its record and checkpoint, the others before them, as one call per epoch would order them).
    `mesh` (a `learners.sharding.device_mesh`) splits the S seeds over its devices (S must divide by their
    number). The chunk program is compiled before the first epoch runs: a MemoryError says so when it cannot
    fit its device (`learners.memory.check_fits`).
    """
    description = description or {}
    chex.assert_tree_shape_prefix((params0, keys), (keys.shape[0],))  # one leading seed axis S on both
    chex.assert_tree_all_finite((params0, norm))  # host-side, once: a NaN start would train NaN silently
    if checkpointer is not None and checkpointer.every % eval_every:
        raise ValueError(f"checkpoint interval {checkpointer.every} must be a multiple of eval_every {eval_every}")
    chunk = eval_every if chunk is None else chunk
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1 epoch, got {chunk}")
    # a copy: the chunks donate the state's buffers, which must not be the caller's params0
    state = jax.tree.map(jnp.copy, jax.vmap(learner.init)(params0))
    run = chunk_step(learner)
    history: list[dict] = []
    start = 0
    if checkpointer is not None and checkpointer.latest() is not None:
        start, state, history, saved = checkpointer.restore(state)
        if saved != json.loads(json.dumps(description)):  # as saved: JSON has lists for tuples, str keys
            raise ValueError(f"{checkpointer.directory} holds a checkpoint of a different run ({saved}); "
                             f"resume with the same settings, or use another output directory")
    if mesh is not None and mesh.devices.size > 1:
        from learners.sharding import replicated, shard_batch

        state, pools, norm, keys = shard_batch((state, pools, norm, keys), mesh)
        ts = jax.device_put(ts, replicated(mesh))
    data = (ts, pools["train_tasks"], pools["train_shots"], keys, norm)
    if start < epochs:  # compiled ahead so that a program too large for the device fails here, not mid-run
        compiled = run.lower(state, *data, np.int32(start), np.int32(start + 1)).compile()
        check_fits(compiled, next(iter(jax.tree.leaves(state)[0].devices())),
                   f"a chunk of outer epochs of {type(learner).__name__} ({keys.shape[0]} seeds)")
    acc, n_acc = None, 0
    epoch = start
    while epoch < epochs:
        stop = min(epoch + chunk, (epoch // eval_every + 1) * eval_every, epochs)
        state, sums = run(state, *data, np.int32(epoch), np.int32(stop))
        acc = sums if acc is None else jax.tree.map(jnp.add, acc, sums)
        n_acc += stop - epoch
        done, record = stop, None
        if progress is not None:  # the chunk's inner epochs before its record and checkpoint, as one call each would
            for e in range(epoch + 1, done):
                progress(e, epochs, None)
        if done % eval_every == 0 or done == epochs:
            record = {"epoch": done} | {f"train/{k.split('/', 1)[1]}" if k.startswith("outer/") else k:
                                        (np.asarray(v) / n_acc).tolist() for k, v in acc.items()}
            if evaluate is not None:
                record |= evaluate(state.params)
            history.append(record)
            acc, n_acc = None, 0
        if checkpointer is not None and record is not None and (checkpointer.due(done) or done == epochs):
            checkpointer.save(done, state, history, description)
        if progress is not None:
            progress(done, epochs, record)
        epoch = done
    return state, history


def training_curve(history: list[dict], key: str = "train/query_loss") -> np.ndarray:
    """The history records' `key` as an array (..., R): leading axes as each record's (seeds S, or S × C for a
    grid), R records in order."""
    return np.moveaxis(np.asarray([r[key] for r in history], float), 0, -1)


def stability(curve, factor: float = 2.0) -> dict:
    """Issue 38's criterion, stated before the 4000-epoch runs: meta-training is stable when no seed's training
    query loss at the end is above `factor` (2) times its minimum along the way.

    curve: (..., R) training query loss of R records per seed (`training_curve(history)`; each record's value is
    the mean over the epochs since the previous one), or (R,) for one seed. A non-finite final loss is unstable.
    Returns {"stable": bool (every seed), "per_seed", "final", "min", "ratio" (final / min): lists shaped like
    the leading axes, "factor"}.
    """
    c = np.asarray(curve, float)
    if c.ndim == 0 or c.shape[-1] == 0:
        raise ValueError(f"stability needs at least one record per seed, got a curve of shape {c.shape}")
    final = c[..., -1]
    low = np.min(np.where(np.isfinite(c), c, np.inf), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = final / low
    ok = np.isfinite(final) & (final <= factor * low)
    return {"stable": bool(ok.all()), "per_seed": ok.tolist(), "final": final.tolist(), "min": low.tolist(),
            "ratio": ratio.tolist(), "factor": factor}
