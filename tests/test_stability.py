"""Issue 38's stability criterion, stated before the 4000-epoch runs: no seed's training query loss at the end
above twice its minimum (`learners.meta_train.stability`), on synthetic curves both ways and a real history."""

import jax
import numpy as np
import pytest
from test_maml import CFG, _pools, mlp, mlp_init, sinusoid_tasks

from learners.maml import make_maml
from learners.meta_train import stability, train, training_curve


def test_a_run_that_ends_near_its_minimum_is_stable():
    r = stability([[1.0, 0.5, 0.2, 0.25, 0.3], [2.0, 1.0, 0.5, 0.4, 0.4]])
    assert r["stable"] and r["per_seed"] == [True, True]
    assert r["final"] == [0.3, 0.4] and r["min"] == [0.2, 0.4] and r["ratio"] == pytest.approx([1.5, 1.0])
    assert stability([1.0, 0.2, 0.4])["stable"], "exactly twice the minimum is still stable"


def test_a_seed_that_rises_above_twice_its_minimum_makes_the_run_unstable():
    # the picture: learns until about half-way, then the training query loss climbs again
    curve = np.array([[1.0, 0.1, 0.05, 0.05, 0.06], [1.0, 0.1, 0.03, 0.2, 0.35]])
    r = stability(curve)
    assert not r["stable"] and r["per_seed"] == [True, False]
    assert r["ratio"][1] == pytest.approx(0.35 / 0.03)
    assert stability(curve, factor=20.0)["stable"]


def test_a_non_finite_end_is_unstable_and_earlier_nans_are_ignored():
    assert not stability([[1.0, 0.5, np.nan]])["stable"]
    assert not stability([[1.0, 0.5, np.inf]])["stable"]
    r = stability([[1.0, np.nan, 0.5]])
    assert r["stable"] and r["min"] == [0.5]
    grid = stability(np.ones((2, 3, 4)))  # seeds × grid configurations × records
    assert np.shape(grid["per_seed"]) == (2, 3) and grid["stable"]
    with pytest.raises(ValueError, match="at least one record"):
        stability(np.ones((2, 0)))


def test_training_curve_reads_a_history_of_train():
    ts = sinusoid_tasks()
    pools, norm = _pools(ts, 2)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    _, h = train(make_maml(CFG, mlp), jax.vmap(mlp_init)(keys), ts, pools, norm, keys, epochs=60, eval_every=20)
    curve = training_curve(h)
    assert curve.shape == (2, 3)
    np.testing.assert_array_equal(curve[:, -1], h[-1]["train/query_loss"])
    assert stability(curve)["stable"]  # 60 epochs of the sinusoid family only go down
