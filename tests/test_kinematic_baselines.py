"""The encoder extrapolations: exact on the motions they assume, scored exactly as the learners are."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from learners import kinematic_baselines as KB
from learners.maml import MAMLConfig, make_maml
from learners.meta_train import make_evaluator
from tasks.taskset import from_streams, stats


def _poly_tasks(order: int, n_tasks=4, n_shots=3, seed=0):
    """Streams whose 2 'encoder' channels (columns 1, 2) are polynomials of time of `order`; column 0 is noise.
    Targets are the encoder channels themselves."""
    rng = np.random.default_rng(seed)
    streams = []
    for _ in range(n_tasks):
        task = []
        for _ in range(n_shots):
            t = np.arange(120, dtype=np.float64) / 100
            c = rng.normal(size=(order + 1, 2))
            q = sum(c[k] * t[:, None] ** k for k in range(order + 1))
            x = np.concatenate([rng.normal(size=(len(t), 1)), q], 1).astype(np.float32)
            task.append((x, q.astype(np.float32)))
        streams.append(task)
    return from_streams(streams, window=20, horizon=8, target_stride=4)


@pytest.mark.parametrize("kind,order", [("hold", 0), ("velocity", 1), ("acceleration", 2)])
def test_each_extrapolation_is_exact_on_the_motion_it_assumes_and_not_beyond(kind, order):
    ts = _poly_tasks(order)
    x = ts.signals[0, :, :20]  # (shots, W, C): the first window of each shot
    offsets = np.array([4, 8])
    w = jnp.asarray(KB.weights(kind, offsets, 10))
    pred = KB.predict(x, w, [1, 2])
    truth = ts.targets[0, :, 20:28][:, [3, 7]]
    np.testing.assert_allclose(pred, truth, atol=2e-4)
    if kind != "acceleration":  # one order more: no longer exact
        ts2 = _poly_tasks(order + 1)
        err = np.abs(KB.predict(ts2.signals[0, :, :20], w, [1, 2]) - ts2.targets[0, :, 20:28][:, [3, 7]])
        assert err.max() > 1e-3


def test_baselines_are_scored_on_the_learners_query_windows_in_the_same_units():
    """The hold baseline through `make_baseline_evaluator` equals a MAML 'learner' that predicts by holding
    (inner learning rate 0) through `make_evaluator`: same windows, same z-scoring, same RMSE."""
    ts = _poly_tasks(1, n_tasks=6)
    split = {"train_tasks": np.arange(3), "test_tasks": np.arange(3, 6), "train_shots": np.arange(3),
             "test_shots": np.arange(3)}
    st = stats(ts, split["train_tasks"])
    seeded = lambda a: jax.tree.map(lambda v: jnp.broadcast_to(jnp.asarray(v), (2, *np.shape(v))), a)  # noqa: E731
    pools, norm = seeded(split), seeded(st)
    key = jax.random.PRNGKey(5)
    offsets = np.array([4, 8])
    w = jnp.asarray(KB.weights("hold", offsets, 1))
    (ms, ss), (mt, sd) = st

    def hold_predict(params, xz):  # the learners see z-scored windows and predict z-scored targets
        raw = xz * ss + ms
        return (jax.vmap(lambda v: KB.predict(v[None], w, [1, 2])[0])(raw) - mt) / sd + 0.0 * params["b"]

    cfg = MAMLConfig(inner_lr=0.0, k_shot=1, eval_windows_per_shot=4)
    learner = make_evaluator(make_maml(cfg, hold_predict), ts, pools, norm, key)({"b": jnp.zeros((2,))})
    base = KB.make_baseline_evaluator(ts, pools, norm, key, [1, 2], offsets, k_shot=1, windows_per_shot=4)("hold", 1)
    np.testing.assert_allclose(base["test/after"], learner["test/after"], rtol=1e-5)
    np.testing.assert_allclose(base["test/after_per_task"], learner["test/after_per_task"], rtol=1e-5)
    np.testing.assert_allclose(base["test/after_rmse_deg"], learner["test/after_rmse_deg"], rtol=1e-5)


def test_the_fit_length_is_tuned_on_training_windows_and_bad_requests_say_why():
    ts = _poly_tasks(2)
    st = stats(ts, np.arange(4))
    fit = KB.tune_fit(ts, np.arange(4), np.arange(3), st, jax.random.PRNGKey(0), [1, 2], [4, 8], "velocity",
                      candidates=(2, 4, 16))
    assert fit == 2  # on a parabola the shortest line extrapolates best
    with pytest.raises(ValueError, match="kind must be one of"):
        KB.weights("jerk", [4], 8)
    with pytest.raises(ValueError, match="more than 2 samples"):
        KB.weights("acceleration", [4], 2)


def test_the_auto_prior_picks_the_extrapolation_that_is_better_on_the_training_tasks():
    from exolab.personalize import decoder_prior

    ts = _poly_tasks(2)  # parabolas: constant acceleration is exact, constant velocity is not
    split = {"train_tasks": np.arange(4), "train_shots": np.arange(3)}
    mt, sd = stats(ts, split["train_tasks"])[1]
    st = ((np.r_[0.0, mt].astype(np.float32), np.r_[1.0, sd].astype(np.float32)), (mt, sd))  # channels 1, 2 = targets
    residual, prior = decoder_prior("auto", ts, split, st, [1, 2], jax.random.PRNGKey(0))
    assert residual == (1, 2) and prior[0] == "acceleration" and prior[2] == (4, 8)
    assert decoder_prior("hold", ts, split, st, [1, 2], jax.random.PRNGKey(0)) == ((1, 2), ())
    assert decoder_prior("none", ts, split, st, [1, 2], jax.random.PRNGKey(0)) == ((), ())
    with pytest.raises(ValueError, match="prior must be one of"):
        decoder_prior("jerk", ts, split, st, [1, 2], jax.random.PRNGKey(0))
