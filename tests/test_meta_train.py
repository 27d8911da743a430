"""The host loop's chunks of outer epochs (`meta_train.chunk_step`): the same training as one call per epoch."""

import dataclasses

import jax
import numpy as np
import pytest
from test_maml import CFG, _pools, mlp, mlp_init, sinusoid_tasks

from learners.checkpoint import Checkpointer
from learners.maml import make_maml
from learners.meta_train import make_evaluator, seed_step, train


@pytest.fixture(scope="module")
def ts():
    return sinusoid_tasks()


def _per_epoch(learner, p0, ts, pools, norm, keys, epochs):
    """The loop before chunks: one jitted call of every seed's outer epoch per epoch."""
    step = seed_step(learner)
    state = jax.vmap(learner.init)(p0)
    for e in range(epochs):
        ek = jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, e)
        state, _ = step(state, ts, pools["train_tasks"], pools["train_shots"], ek, norm)
    return state


def test_chunks_of_epochs_train_as_one_call_per_epoch_and_leave_the_callers_params(ts):
    pools, norm = _pools(ts, 2)
    maml = make_maml(dataclasses.replace(CFG, epochs=7), mlp)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    p0 = jax.vmap(mlp_init)(keys)
    before = jax.tree.map(np.array, p0)
    ref = _per_epoch(maml, p0, ts, pools, norm, keys, 7)
    runs = {c: train(maml, p0, ts, pools, norm, keys, epochs=7, eval_every=4, chunk=c) for c in (1, 3, None)}
    for c, (state, hist) in runs.items():
        assert int(state.epoch[0]) == 7 and [r["epoch"] for r in hist] == [4, 7], c
        for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(ref.params), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7, err_msg=f"chunk {c}")
    # chunks of 4 + 3 epochs (the default, eval_every) against chunks of 1: the same records
    for k, v in runs[1][1][-1].items():
        np.testing.assert_allclose(runs[None][1][-1][k], v, rtol=1e-5, err_msg=k)
    for a, b in zip(jax.tree.leaves(p0), jax.tree.leaves(before), strict=True):  # donation took a copy
        np.testing.assert_array_equal(a, b)


def test_a_chunked_run_resumes_at_a_checkpoint_and_reports_every_epoch(ts, tmp_path):
    pools, norm = _pools(ts)
    maml = make_maml(CFG, mlp)
    keys = jax.random.PRNGKey(7)[None]
    p0 = jax.vmap(mlp_init)(keys)
    ev = make_evaluator(maml, ts, pools, norm, jax.random.PRNGKey(9), targets_in_rad=False)
    full, h_full = train(maml, p0, ts, pools, norm, keys, epochs=9, eval_every=3, evaluate=ev, chunk=1)
    ck = Checkpointer(tmp_path / "ck", every=6)
    train(maml, p0, ts, pools, norm, keys, epochs=6, eval_every=3, evaluate=ev, checkpointer=ck)
    assert ck.latest() == 6
    seen = []
    resumed, h_res = train(maml, p0, ts, pools, norm, keys, epochs=9, eval_every=3, evaluate=ev, checkpointer=ck,
                           progress=lambda e, n, r: seen.append((e, r is not None)))
    ck.close()
    assert seen == [(7, False), (8, False), (9, True)]
    np.testing.assert_allclose(resumed.params["w2"], full.params["w2"], rtol=1e-6)
    assert [r["epoch"] for r in h_res] == [3, 6, 9]
    assert h_res[-1]["test/after"] == pytest.approx(h_full[-1]["test/after"], rel=1e-5)
    with pytest.raises(ValueError, match="chunk must be"):
        train(maml, p0, ts, pools, norm, keys, epochs=2, eval_every=1, chunk=0)
