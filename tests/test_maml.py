"""MAML: meta-gradient against finite differences, a tiny sinusoid family learned to a threshold, seeds
vmapped, and checkpoint resume equal to an uninterrupted run."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from learners.checkpoint import Checkpointer
from learners.maml import MAMLConfig, make_maml, outer_adam
from learners.meta_train import make_evaluator, train
from learners.pooled import make_pooled
from tasks.taskset import from_streams, sample_episode


def sinusoid_tasks(n_tasks=40, n_shots=5, length=64, seed=0):
    """Task i: y = a_i sin(x + b_i); a window is one sample x, its target y at that x (next index)."""
    rng = np.random.default_rng(seed)
    streams = []
    for _ in range(n_tasks):
        a, b = rng.uniform(0.5, 2.0), rng.uniform(0, np.pi)
        shots = []
        for _ in range(n_shots):
            x = rng.uniform(-5, 5, length).astype(np.float32)
            y = np.zeros(length, np.float32)
            y[1:] = a * np.sin(x[:-1] + b)
            shots.append((x[:, None], y[:, None]))
        streams.append(shots)
    return from_streams(streams, window=1, horizon=1)


def mlp_init(key, hidden=32):
    k1, k2, k3 = jax.random.split(key, 3)
    return {"w1": jax.random.normal(k1, (1, hidden)), "b1": jnp.zeros(hidden),
            "w2": jax.random.normal(k2, (hidden, hidden)) / np.sqrt(hidden), "b2": jnp.zeros(hidden),
            "w3": jax.random.normal(k3, (hidden, 1)) / np.sqrt(hidden), "b3": jnp.zeros(1)}


def mlp(p, x):
    """x (B, 1, 1) -> (B, 1, 1)"""
    h = jnp.tanh(x[:, 0] @ p["w1"] + p["b1"])
    h = jnp.tanh(h @ p["w2"] + p["b2"])
    return (h @ p["w3"] + p["b3"])[:, None]


CFG = MAMLConfig(inner_lr=0.05, inner_steps=3, outer_lr=3e-3, n_way=8, k_shot=1, windows_per_shot=10,
                 eval_windows_per_shot=10, epochs=400, eval_every=100)


@pytest.fixture(scope="module")
def ts():
    return sinusoid_tasks()


def _pools(ts, n=1):
    tasks = np.arange(ts.n_tasks)
    pools = {"train_tasks": tasks[:30], "test_tasks": tasks[30:], "train_shots": np.arange(5),
             "test_shots": np.arange(5)}
    norm = ((np.zeros(1, np.float32), np.ones(1, np.float32)),) * 2
    return jax.tree.map(lambda a: jnp.broadcast_to(jnp.asarray(a), (n, *np.shape(a))), (pools, norm))


@pytest.mark.parametrize("first_order", [False, True])
def test_meta_gradient_matches_finite_differences(ts, first_order):
    cfg = dataclasses.replace(CFG, inner_lr=0.3, first_order=first_order)
    maml = make_maml(cfg, mlp)
    with jax.enable_x64(True):
        params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), mlp_init(jax.random.PRNGKey(0), 4))
        ep = sample_episode(jax.random.PRNGKey(1), ts, jnp.arange(30), 4, 1, 8)
        ep = jax.tree.map(lambda a: a.astype(jnp.float64) if a.dtype == jnp.float32 else a, ep)
        loss = jax.jit(lambda p: maml.meta_loss(p, ep)[0])
        g = jax.grad(lambda p: maml.meta_loss(p, ep)[0])(params)["w2"]
        d = np.random.default_rng(0).normal(size=g.shape)
        eps = 1e-5
        fd = (loss(params | {"w2": params["w2"] + eps * d}) - loss(params | {"w2": params["w2"] - eps * d})) / (2 * eps)
        # the exact meta-gradient differentiates through the inner loop
        exact = float(jnp.sum(g * d))
    if first_order:
        assert abs(exact - float(fd)) > 1e-3 * abs(float(fd)), "first-order should differ from the true gradient"
    else:
        assert exact == pytest.approx(float(fd), rel=1e-6, abs=1e-9)


def test_maml_learns_sinusoids_and_beats_pooled_fine_tuning(ts):
    (pools, norm) = _pools(ts)
    maml = make_maml(CFG, mlp)
    keys = jax.random.PRNGKey(3)[None]
    p0 = jax.vmap(mlp_init)(keys)
    ev = make_evaluator(maml, ts, pools, norm, jax.random.PRNGKey(9), targets_in_rad=False)
    _, h_maml = train(maml, p0, ts, pools, norm, keys, epochs=CFG.epochs, eval_every=CFG.eval_every, evaluate=ev)
    _, h_pool = train(make_pooled(CFG, mlp, lr=3e-3), p0, ts, pools, norm, keys, epochs=CFG.epochs,
                      eval_every=CFG.eval_every, evaluate=ev)
    maml_after, pooled_after = h_maml[-1]["test/after"][0], h_pool[-1]["test/after"][0]
    var = float(np.var(np.asarray(ts.targets[30:])))
    # unseen tasks: 3 SGD steps on 10 points take MAML far below the targets' variance and below the
    # pooled model fine-tuned the same way (which can only learn the family's mean, ~0)
    assert maml_after < 0.3 * var, (maml_after, var)
    assert maml_after < 0.6 * pooled_after, (maml_after, pooled_after)
    assert h_maml[-1]["test/after"][0] < h_maml[-1]["test/before"][0]


def test_seeds_are_vmapped_and_equal_to_single_runs(ts):
    pools1, norm1 = _pools(ts, 1)
    pools2, norm2 = _pools(ts, 2)
    maml = make_maml(dataclasses.replace(CFG, epochs=5), mlp)
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    p0 = jax.vmap(mlp_init)(keys)
    both, _ = train(maml, p0, ts, pools2, norm2, keys, epochs=5, eval_every=5)
    one, _ = train(maml, jax.tree.map(lambda a: a[1:], p0), ts, pools1, norm1, keys[1:], epochs=5, eval_every=5)
    np.testing.assert_allclose(both.params["w2"][1], one.params["w2"][0], rtol=1e-5, atol=1e-6)
    assert not np.allclose(both.params["w2"][0], both.params["w2"][1])


def test_killed_run_resumes_to_the_uninterrupted_result(ts, tmp_path):
    pools, norm = _pools(ts)
    maml = make_maml(CFG, mlp)
    keys = jax.random.PRNGKey(7)[None]
    p0 = jax.vmap(mlp_init)(keys)
    ev = make_evaluator(maml, ts, pools, norm, jax.random.PRNGKey(9), targets_in_rad=False)
    kw = dict(eval_every=2, evaluate=ev, description={"run": "a"})
    full, h_full = train(maml, p0, ts, pools, norm, keys, epochs=6, **kw)
    ck = Checkpointer(tmp_path / "ck", every=2)
    train(maml, p0, ts, pools, norm, keys, epochs=4, checkpointer=ck, **kw)  # "killed" after epoch 4
    assert ck.latest() == 4
    seen = []
    resumed, h_res = train(maml, p0, ts, pools, norm, keys, epochs=6, checkpointer=ck,
                           progress=lambda e, n, r: seen.append(e), **kw)
    assert seen == [5, 6], "the resumed run must start after the checkpoint"
    np.testing.assert_allclose(resumed.params["w2"], full.params["w2"], rtol=1e-6)
    assert [r["epoch"] for r in h_res] == [2, 4, 6]
    assert h_res[-1]["test/after"] == pytest.approx(h_full[-1]["test/after"], rel=1e-5)
    with pytest.raises(ValueError, match="different run"):
        train(maml, p0, ts, pools, norm, keys, epochs=8, checkpointer=ck, **(kw | {"description": {"run": "b"}}))
    ck.close()


def test_outer_adam_is_constant_by_default_and_cosine_decays_to_a_tenth():
    """Adam's step on a constant gradient is about the learning rate: the study's stays at outer_lr, the cosine
    schedule ends at a tenth of it after `epochs` steps."""
    cfg = MAMLConfig(outer_lr=0.01, epochs=50)
    g, p = {"w": jnp.ones(3)}, {"w": jnp.zeros(3)}

    def steps(opt):
        s = opt.init(p)
        sizes = []
        for _ in range(cfg.epochs + 1):
            u, s = opt.update(g, s, p)
            sizes.append(float(-u["w"][0]))
        return np.asarray(sizes)

    const, cos = steps(outer_adam(cfg)), steps(outer_adam(cfg, "cosine"))
    np.testing.assert_allclose(const, 0.01, rtol=1e-3)
    np.testing.assert_allclose(cos[[0, 25, 50]], [0.01, 0.0055, 0.001], rtol=1e-3)
    with pytest.raises(ValueError, match="must be one of constant, cosine"):
        outer_adam(cfg, "step")


def test_bad_configs_are_rejected_with_clear_errors(ts):
    with pytest.raises(ValueError, match="inner_optimizer"):
        MAMLConfig(inner_optimizer="rmsprop")
    with pytest.raises(ValueError, match="inner_steps"):
        MAMLConfig(inner_steps=0)
    with pytest.raises(ValueError, match="leaves no query"):
        sample_episode(jax.random.PRNGKey(0), ts, jnp.arange(30), 4, 5, 2)
    with pytest.raises(ValueError, match="multiple of eval_every"):
        pools, norm = _pools(ts)
        train(make_maml(CFG, mlp), jax.vmap(mlp_init)(jax.random.PRNGKey(0)[None]), ts, pools, norm,
              jax.random.PRNGKey(0)[None], epochs=2, eval_every=2, checkpointer=Checkpointer("/tmp/unused", 3))


def test_configurations_trained_as_one_grid_follow_their_standalone_runs(ts):
    """GridMAML pads each configuration's episode and weights the padding 0: params, training metrics and
    evaluations equal each configuration's own run up to rounding."""
    from learners.maml_grid import GridMAML
    from learners.meta_train import make_grid_evaluator

    pools, norm = _pools(ts, 2)
    cfg = dataclasses.replace(CFG, epochs=4, eval_every=2)
    base = make_maml(cfg, mlp)
    shapes = ((3, 1), (5, 2))  # both the task and the window counts padded
    grid = GridMAML(base, shapes)
    keys = jax.random.split(jax.random.PRNGKey(11), 2)
    p0 = jax.vmap(mlp_init)(keys)
    ev = make_grid_evaluator(grid, ts, pools, norm, jax.random.PRNGKey(9), targets_in_rad=False)
    state, hist = train(grid, p0, ts, pools, norm, keys, epochs=4, eval_every=2, evaluate=ev)
    assert state.params["w2"].shape == (2, 2, 32, 32)
    for c, m in enumerate(grid.members):
        assert (m.config.n_way, m.config.k_shot) == shapes[c]
        ev1 = make_evaluator(m, ts, pools, norm, jax.random.PRNGKey(9), targets_in_rad=False)
        one, h1 = train(m, p0, ts, pools, norm, keys, epochs=4, eval_every=2, evaluate=ev1)
        np.testing.assert_allclose(state.params["w2"][:, c], one.params["w2"], rtol=1e-4, atol=1e-5)
        for rec, rec1 in zip(hist, h1, strict=True):
            for k in ("train/query_loss", "inner/first_loss", "test/after"):
                np.testing.assert_allclose(np.asarray(rec[k])[:, c], rec1[k], rtol=1e-4)
    # the configurations really differ (else the test could not tell them apart)
    assert not np.allclose(state.params["w2"][:, 0], state.params["w2"][:, 1])
