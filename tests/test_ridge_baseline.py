"""The ridge regression baseline (the field's standard method): it learns what is linear in its features, the
per-user calibration uses only the test task's support windows, and it is scored on the learners' windows."""

import jax
import jax.numpy as jnp
import numpy as np

from learners import ridge_baseline as RB
from learners.kinematic_baselines import make_baseline_evaluator
from tasks.taskset import from_streams, stats


def _tasks(n_tasks=8, n_shots=3, seed=0, gain_spread=0.0):
    """Channel 0 'EMG' leads the target: the target 8 samples ahead is gain × channel 0 now (a per-task gain when
    gain_spread > 0); channels 1, 2 are the target itself (the 'encoders')."""
    rng = np.random.default_rng(seed)
    streams = []
    for i in range(n_tasks):
        gain = 1.0 + gain_spread * (i - n_tasks / 2) / n_tasks
        task = []
        for _ in range(n_shots):
            u = np.convolve(rng.normal(size=300), np.ones(10) / 10, mode="same")
            q = np.zeros((300, 2))
            q[8:, 0] = gain * u[:-8]
            q[8:, 1] = -gain * u[:-8]
            x = np.concatenate([u[:, None], q], 1).astype(np.float32)
            task.append((x, q.astype(np.float32)))
        streams.append(task)
    return from_streams(streams, window=20, horizon=8, target_stride=8)


def _setup(ts, n_train=4):
    n = ts.n_tasks
    split = {"train_tasks": np.arange(n_train), "test_tasks": np.arange(n_train, n),
             "train_shots": np.arange(ts.n_shots), "test_shots": np.arange(ts.n_shots)}
    st = stats(ts, split["train_tasks"])
    seeded = lambda a: jax.tree.map(lambda v: jnp.broadcast_to(jnp.asarray(v), (2, *np.shape(v))), a)  # noqa: E731
    return split, st, seeded(split), seeded(st)


def test_ridge_learns_a_linear_lead_that_holding_the_encoders_cannot():
    ts = _tasks()
    split, st, pools, norm = _setup(ts)
    key = jax.random.PRNGKey(3)
    r = RB.make_ridge_evaluator(ts, pools, norm, key, [1, 2], (), split["train_tasks"], split["train_shots"], st,
                                k_shot=1, windows_per_shot=16, targets_in_rad=False)()
    hold = make_baseline_evaluator(ts, pools, norm, key, [1, 2], np.array([8]), k_shot=1, windows_per_shot=16,
                                   targets_in_rad=False)("hold", 1)
    for proto in ("pooled", "calibration"):
        assert np.max(r[proto]["test/after"]) < 1e-3, (proto, r[proto])
        assert r[proto]["lambda"] in RB.LAMBDAS
    assert np.min(hold["test/after"]) > 0.1  # the target is not predictable from the encoders alone


def test_calibration_fits_each_user_where_the_pooled_fit_cannot():
    """Users with different gains: one pooled regression is wrong for the others, each user's own support
    windows calibrate it."""
    ts = _tasks(gain_spread=1.6)
    split, st, pools, norm = _setup(ts)
    r = RB.make_ridge_evaluator(ts, pools, norm, jax.random.PRNGKey(4), [1, 2], (), split["train_tasks"],
                                split["train_shots"], st, k_shot=1, windows_per_shot=16, targets_in_rad=False)()
    assert np.mean(r["calibration"]["test/after"]) < 0.2 * np.mean(r["pooled"]["test/after"]), r


def test_features_and_fit():
    x = jnp.arange(2 * 20 * 3, dtype=jnp.float32).reshape(2, 20, 3)
    F = RB.features(x, (jnp.zeros(3), jnp.ones(3)), recent=4)
    np.testing.assert_allclose(F[0, :3], x[0, -1])
    np.testing.assert_allclose(F[0, 3:6], x[0, -4:].mean(0))
    assert F.shape == (2, 7) and np.all(F[:, -1] == 1)
    rng = np.random.default_rng(0)
    Fm = jnp.asarray(np.c_[rng.normal(size=(50, 4)), np.ones(50)], jnp.float32)
    W = np.array([[1.0], [-2.0], [0.5], [0.0], [3.0]], np.float32)
    R = (Fm @ W).reshape(50, 1, 1)
    np.testing.assert_allclose(RB.fit(Fm, R, 1e-6), W, atol=1e-3)
    # the penalty shrinks the slopes but never the bias
    Wl = np.asarray(RB.fit(Fm, R, 1e6))
    assert np.abs(Wl[:4]).max() < 0.01 and abs(Wl[4, 0] - float(R.mean())) < 0.1


def test_encoder_channels_only_twin_cannot_use_the_lead():
    """`channels` restricts the features: on the encoders alone the regression loses the EMG's lead."""
    ts = _tasks()
    split, st, pools, norm = _setup(ts)
    r = RB.make_ridge_evaluator(ts, pools, norm, jax.random.PRNGKey(3), [1, 2], (), split["train_tasks"],
                                split["train_shots"], st, k_shot=1, windows_per_shot=16, targets_in_rad=False,
                                channels=[1, 2])()
    for proto in ("pooled", "calibration"):
        assert np.min(r[proto]["test/after"]) > 0.1, (proto, r[proto])
    F = RB.features(jnp.ones((4, 20, 3)), (jnp.zeros(3), jnp.ones(3)), channels=[1, 2])
    assert F.shape == (4, 5)
