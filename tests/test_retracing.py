"""Silent retracing guarded with `chex.assert_max_traces`: the episode sampler, the seed-vmapped MAML and pooled
steps of the host loop and the evaluator each compile once for a run, whatever keys, epochs and pools of the same
shape they are called with; and the learners' chex assertions refuse malformed inputs at their boundaries."""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_maml import CFG, _pools, mlp, mlp_init, sinusoid_tasks

from learners import gait_train
from learners.maml import make_maml
from learners.meta_train import make_evaluator, train
from learners.pooled import make_pooled
from tasks.taskset import sample_episode


@pytest.fixture(scope="module")
def ts():
    return sinusoid_tasks()


@pytest.fixture(autouse=True)
def _fresh_trace_counter():
    chex.clear_trace_counter()
    yield
    chex.clear_trace_counter()


class Counted:
    """A learner whose method `method` may be traced at most `n` times; everything else is the learner's."""

    def __init__(self, learner, method: str, n: int = 1):
        self._learner = learner
        setattr(self, method, chex.assert_max_traces(getattr(learner, method), n=n))

    def __getattr__(self, name):
        return getattr(self._learner, name)


def test_the_episode_sampler_compiles_once_for_any_key_and_pool(ts):
    draw = jax.jit(chex.assert_max_traces(lambda key, pool: sample_episode(key, ts, pool, 4, 1, 8), n=1))
    for i in range(3):
        ep = draw(jax.random.PRNGKey(i), jnp.arange(10 * i, 10 * i + 30) % ts.n_tasks)
    assert ep.support_x.shape == (4, 8, 1, 1) and ep.query_x.shape == (4, 4 * 8, 1, 1)
    with pytest.raises(AssertionError, match="traced"):  # a new pool size is a new program: counted
        draw(jax.random.PRNGKey(0), jnp.arange(20))


@pytest.mark.parametrize("learner", ["maml", "pooled"])
def test_the_host_loop_compiles_its_step_once_per_run(ts, learner):
    """`meta_train.train` compiles the seed-vmapped step ahead (its memory check) and then calls it for every
    epoch with new keys and the state it returned: one trace in all, and one for the evaluator's program."""
    pools, norm = _pools(ts, 2)
    cfg = dataclasses.replace(CFG, epochs=4, eval_every=2)
    base = make_maml(cfg, mlp) if learner == "maml" else make_pooled(cfg, mlp)
    ev = make_evaluator(Counted(make_maml(cfg, mlp), "evaluate"), ts, pools, norm, jax.random.PRNGKey(9),
                        targets_in_rad=False)
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    state, history = train(Counted(base, "outer_step"), jax.vmap(mlp_init)(keys), ts, pools, norm, keys,
                           epochs=cfg.epochs, eval_every=cfg.eval_every, evaluate=ev)
    assert [r["epoch"] for r in history] == [2, 4] and int(state.epoch[0]) == 4


def test_the_learners_boundaries_refuse_malformed_inputs(ts):
    pools, norm = _pools(ts, 1)
    maml = make_maml(CFG, mlp)
    keys = jax.random.PRNGKey(0)[None]
    p0 = jax.vmap(mlp_init)(keys)
    with pytest.raises(AssertionError, match="non-finite"):  # a NaN start would train NaN silently
        train(maml, jax.tree.map(lambda a: a.at[0].set(jnp.nan), p0), ts, pools, norm, keys, epochs=1, eval_every=1)
    with pytest.raises(AssertionError, match="shape prefix|leading"):  # params without the seed axis
        train(maml, mlp_init(keys[0]), ts, pools, norm, keys, epochs=1, eval_every=1)
    ep = sample_episode(jax.random.PRNGKey(1), ts, jnp.arange(30), 4, 1, 8)
    with pytest.raises(AssertionError, match="rank"):  # a single task's windows passed as an episode
        maml.meta_loss(mlp_init(keys[0]), ep.replace(support_x=ep.support_x[0]))
    with pytest.raises(AssertionError):  # support windows and targets of different lengths
        maml.adapt(mlp_init(keys[0]), ep.support_x[0], ep.support_y[0, :3])
    x = np.zeros((50, 40, 8), np.float32)
    x[3, 5, 2] = np.inf
    with pytest.raises(AssertionError, match="non-finite"):
        gait_train.fit(x, np.zeros(50, np.int32), progress=False)
