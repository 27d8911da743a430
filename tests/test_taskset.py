"""TaskSet padding, training-only statistics, and the jittable N-way K-shot sampler."""

import jax
import numpy as np
import pytest

from tasks.taskset import from_streams, normalise, sample_episode, stats


def _toy(n_tasks=6, n_shots=5, seed=0):
    rng = np.random.default_rng(seed)
    streams = []
    for t in range(n_tasks):
        task = []
        for s in range(n_shots):
            L = int(rng.integers(60, 90))
            x = np.full((L, 3), t, np.float32) + np.arange(L, dtype=np.float32)[:, None] / 100
            y = np.full((L, 2), 10 * t + s, np.float32)
            task.append((x, y))
        streams.append(task)
    return from_streams(streams, window=8, horizon=4, target_stride=2, task_names=tuple(f"t{i}" for i in range(6)))


def test_episode_shapes_and_task_identity():
    ts = _toy()
    ep = jax.jit(lambda k: sample_episode(k, ts, np.arange(6), n_way=3, k_shot=2, windows_per_shot=4))(
        jax.random.PRNGKey(0)
    )
    assert ep.support_x.shape == (3, 8, 8, 3) and ep.query_x.shape == (3, 12, 8, 3)
    assert ep.support_y.shape == (3, 8, 2, 2) and ep.query_y.shape == (3, 12, 2, 2)
    tasks = np.asarray(ep.task_ids)
    assert len(set(tasks)) == 3
    np.testing.assert_allclose(np.floor(np.asarray(ep.support_x[:, :, 0, 0])), tasks[:, None] * np.ones((1, 8)))
    # support and query shots are disjoint: target value encodes the shot
    for i in range(3):
        s_shots = set((np.asarray(ep.support_y[i, :, 0, 0]) - 10 * tasks[i]).astype(int))
        q_shots = set((np.asarray(ep.query_y[i, :, 0, 0]) - 10 * tasks[i]).astype(int))
        assert len(s_shots) == 2 and len(q_shots) == 3 and not s_shots & q_shots


def test_windows_never_reach_padding():
    ts = _toy()
    ep = jax.jit(lambda k: sample_episode(k, ts, np.arange(6), 6, 1, 64))(jax.random.PRNGKey(3))
    # padding repeats the last sample; real streams rise by 0.01 per sample, so a padded window would be flat
    x = np.asarray(ep.query_x[..., 0])
    assert np.all(np.diff(x, axis=-1) > 0.005)


def test_tasks_shots_and_window_starts_are_uniform():
    """Over 4000 episodes: each of 6 tasks in half the 3-way episodes, each shot of a task its support shot in a
    fifth, and every valid window start of a shot drawn, the first and last included, about equally often."""
    ts = _toy()
    ep = jax.jit(jax.vmap(lambda k: sample_episode(k, ts, np.arange(6), 3, 1, 8)))(
        jax.random.split(jax.random.PRNGKey(5), 4000))
    tasks = np.asarray(ep.task_ids)
    np.testing.assert_allclose(np.bincount(tasks.ravel(), minlength=6) / 4000, 0.5, atol=0.03)
    shots = (np.asarray(ep.support_y[:, :, 0, 0, 0]) - 10 * tasks).astype(int)  # target value encodes the shot
    for t in range(6):
        np.testing.assert_allclose(np.bincount(shots[tasks == t], minlength=5) / np.sum(tasks == t), 0.2, atol=0.03)
    x = np.asarray(ep.support_x[:, :, :, 0, 0])  # first sample of each window: task + start / 100
    starts = np.rint((x - tasks[..., None]) * 100).astype(int)
    sel = (tasks[..., None] == 0) & (shots[..., None] == 0) & np.ones_like(starts, bool)
    hi = int(ts.lengths[0, 0]) - ts.window - ts.horizon + 1
    counts = np.bincount(starts[sel], minlength=hi)
    assert len(counts) == hi and counts.min() > 0.5 * counts.mean() and counts.max() < 1.5 * counts.mean(), counts


def test_pools_restrict_tasks_and_errors_are_clear():
    ts = _toy()
    ep = sample_episode(jax.random.PRNGKey(1), ts, np.array([4, 5]), n_way=2, k_shot=1, windows_per_shot=2)
    assert set(np.asarray(ep.task_ids)) == {4, 5}
    with pytest.raises(ValueError, match="no query shot"):
        sample_episode(jax.random.PRNGKey(1), ts, np.arange(6), 2, 5, 2)
    with pytest.raises(ValueError, match="exceeds"):
        sample_episode(jax.random.PRNGKey(1), ts, np.arange(2), 3, 1, 2)


def test_normalise_with_training_statistics_only():
    ts = _toy()
    sig_stats, tgt_stats = stats(ts, task_ids=[0, 1, 2])
    n = normalise(ts, sig_stats, tgt_stats)
    s2, _ = stats(n, task_ids=[0, 1, 2])
    np.testing.assert_allclose(s2[0], 0, atol=1e-4)
    np.testing.assert_allclose(s2[1], 1, atol=1e-3)
    s_test, _ = stats(n, task_ids=[3, 4, 5])
    assert np.all(s_test[0] > 1.0), "test tasks keep their own offset: stats came from training tasks only"
