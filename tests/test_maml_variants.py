"""MAML's adaptation options (issue 38): learned inner rates per parameter (Meta-SGD) or per array and step
(LSLR), MAML++'s multi-step loss and first-to-second-order annealing, head-only adaptation (ANIL) and
meta-gradient clipping — each changes what it claims, and each learns the sinusoid family of test_maml."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from test_maml import CFG, _pools, mlp, mlp_init, sinusoid_tasks

from learners.maml import MAMLConfig, make_maml, msl_weights
from learners.meta_train import make_evaluator, train
from tasks.taskset import sample_episode

HEAD = ("w3", "b3")  # the test MLP's output layer


@pytest.fixture(scope="module")
def ts():
    return sinusoid_tasks()


@pytest.fixture(scope="module")
def ep(ts):
    return sample_episode(jax.random.PRNGKey(1), ts, jnp.arange(30), 4, 1, 8)


def _params(hidden=8):
    return mlp_init(jax.random.PRNGKey(0), hidden)


def _grad(maml, params, ep, epoch=0):
    return jax.jit(lambda p, e: jax.grad(lambda p: maml.meta_loss(p, ep, epoch=e)[0])(p))(params, epoch)


def _close(a, b, **kw):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(x, y, **kw)


def test_defaults_are_the_plain_maml_and_bad_options_are_rejected():
    c = MAMLConfig()
    assert (c.inner_lr_mode, c.rates_outer_lr, c.multi_step_loss, c.first_order_until, c.adapt_only, c.head,
            c.outer_clip) == ("fixed", None, False, 0, "all", (), None)
    state = make_maml(c, mlp).init(_params())
    assert set(state.params) == set(_params()), "without learned rates the meta-parameters are the network's"
    for bad, match in ((dict(inner_lr_mode="meta_sgd"), "inner_lr_mode"), (dict(adapt_only="body"), "adapt_only"),
                       (dict(head="head"), "tuple of parameter names"), (dict(head=("w3",)), "adapt_only"),
                       (dict(msl_epochs=0), "msl_epochs"), (dict(first_order_until=-1), "first_order_until"),
                       (dict(first_order=True, first_order_until=5), "set one of them"),
                       (dict(outer_clip=0.0), "outer_clip"), (dict(rates_outer_lr=0.1), "rates_outer_lr"),
                       (dict(inner_lr_mode="per_param", inner_lr=0.0), "> 0")):
        with pytest.raises(ValueError, match=match):
            MAMLConfig(**bad)


@pytest.mark.parametrize("mode", ["per_param", "per_layer_step"])
def test_learned_inner_rates_are_meta_parameters_that_move(ts, ep, mode):
    cfg = dataclasses.replace(CFG, inner_lr_mode=mode)
    maml, fixed = make_maml(cfg, mlp), make_maml(CFG, mlp)
    p = _params()
    state = maml.init(p)
    rates = state.params["log_inner_lr"]
    for name, r in rates.items():  # Meta-SGD: one rate per element; LSLR: one per array and inner step
        assert r.shape == (p[name].shape if mode == "per_param" else (cfg.inner_steps,))
    np.testing.assert_allclose(jnp.exp(rates["w2"]), cfg.inner_lr, rtol=1e-6)
    x, y = ep.support_x[0], ep.support_y[0]
    # at their initial values the learned rates are the fixed-rate loop
    _close(maml.adapt(state.params, x, y)[0], fixed.adapt(p, x, y)[0], rtol=1e-5, atol=1e-7)
    assert maml.network(state.params) is p
    g = _grad(maml, state.params, ep)["log_inner_lr"]
    for name, r in g.items():
        assert np.all(np.abs(np.asarray(r)).max() > 0), f"no meta-gradient for {name}'s rates"
        if mode == "per_layer_step":
            assert np.all(np.asarray(r) != 0), f"a step of {name} without meta-gradient"
    new, metrics = jax.jit(maml.update)(state, ep)
    assert not np.allclose(new.params["log_inner_lr"]["w2"], rates["w2"])
    assert float(metrics["inner/lr_mean"]) == pytest.approx(cfg.inner_lr, rel=1e-5)
    assert not np.allclose(maml.adapt(new.params, x, y)[0]["w2"], fixed.adapt(new.params["net"], x, y)[0]["w2"])
    # a network's params alone (a pooled model) are adapted at the fixed rate
    _close(maml.adapt(p, x, y)[0], fixed.adapt(p, x, y)[0], rtol=1e-6)


def test_learned_rates_get_their_own_outer_learning_rate(ep):
    """Adam's first step moves every parameter with a gradient by its learning rate: the log rates by
    rates_outer_lr, the network by outer_lr."""
    cfg = dataclasses.replace(CFG, inner_lr_mode="per_layer_step", rates_outer_lr=0.2)
    maml = make_maml(cfg, mlp)
    state = maml.init(_params())
    new, _ = jax.jit(maml.update)(state, ep)
    d = jax.tree.map(lambda a, b: np.abs(np.asarray(a - b)), new.params, state.params)
    np.testing.assert_allclose(d["log_inner_lr"]["w2"], 0.2, rtol=1e-3)
    np.testing.assert_allclose(d["net"]["w2"].max(), CFG.outer_lr, rtol=1e-3)


def test_lslr_rates_are_per_step(ep):
    """With step 0's rates at ~0, two LSLR steps are one fixed-rate step."""
    cfg = dataclasses.replace(CFG, inner_lr_mode="per_layer_step", inner_steps=2)
    maml = make_maml(cfg, mlp)
    meta = maml.init(_params()).params
    meta["log_inner_lr"] = jax.tree.map(lambda r: r.at[0].set(-60.0), meta["log_inner_lr"])
    x, y = ep.support_x[0], ep.support_y[0]
    one = make_maml(dataclasses.replace(CFG, inner_steps=1), mlp).adapt(_params(), x, y)[0]
    _close(maml.adapt(meta, x, y)[0], one, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="for 2 inner steps"):
        maml.adapt(meta, x, y, steps=3)


def test_head_only_adaptation_leaves_the_body_and_still_meta_learns_it(ep):
    maml = make_maml(dataclasses.replace(CFG, adapt_only="head", head=HEAD), mlp)
    p = _params()
    adapted, losses = maml.adapt(p, ep.support_x[0], ep.support_y[0])
    for k in p:
        assert np.array_equal(adapted[k], p[k]) == (k not in HEAD), k
    assert losses[-1] < losses[0]
    g = _grad(maml, p, ep)
    assert np.abs(np.asarray(g["w1"])).max() > 0, "the body gets meta-gradients through the adapted head"
    with pytest.raises(ValueError, match="no head entry"):
        make_maml(dataclasses.replace(CFG, adapt_only="head"), mlp).adapt(p, ep.support_x[0], ep.support_y[0])


@pytest.mark.parametrize("name,head", [("attention_cnn_lstm", "head"), ("bilstm", "Dense_0"),
                                       ("parallel_cnn_lstm", "Dense_1")])
def test_the_decoders_head_is_their_output_layer(name, head):
    from learners.networks.decoders import make_decoder

    dec = make_decoder(name, 2, 3, hidden=4, features=4)
    shapes = jax.eval_shape(dec.init, jax.random.PRNGKey(0), jnp.zeros((16, 5)))
    maml = make_maml(dataclasses.replace(CFG, adapt_only="head"), lambda p, x: x)
    assert maml.head_names(shapes) == (head,)
    out = shapes["params"][head]["kernel"].shape[-1]
    assert out == (3 if name == "attention_cnn_lstm" else 2 * 3), "the head emits the predictions"


def test_outer_clip_bounds_the_update(ep):
    p = _params()
    sgd = make_maml(CFG, mlp, outer_opt=optax.sgd(1.0))
    clipped = make_maml(dataclasses.replace(CFG, outer_clip=1e-3), mlp, outer_opt=optax.sgd(1.0))
    for maml, bound in ((sgd, None), (clipped, 1e-3)):
        state = maml.init(p)
        new, metrics = maml.update(state, ep)
        step = float(optax.tree.norm(jax.tree.map(jnp.subtract, new.params, state.params)))
        if bound is None:
            assert step == pytest.approx(float(metrics["outer/grad_norm"]), rel=1e-5) and step > 1e-2
        else:
            assert step == pytest.approx(bound, rel=1e-4), "clipped to the bound"


def test_msl_weights_sum_to_one_and_anneal_to_the_last_step():
    steps, E = 4, 100
    w = np.asarray(jax.vmap(lambda e: msl_weights(e, steps, E))(jnp.arange(E + 5)))
    np.testing.assert_allclose(w.sum(1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(w[0], 0.25)
    assert np.all(np.diff(w[:, :-1], axis=0) <= 0) and np.all(np.diff(w[:, -1]) >= 0)
    np.testing.assert_allclose(w[50, :-1], 0.125, rtol=1e-5)  # halfway down, linearly
    np.testing.assert_allclose(w[E - 2, :-1], 0.03 / steps, rtol=1e-5)  # MAML++'s floor, reached at 97 %
    np.testing.assert_array_equal(w[E:], np.tile([0, 0, 0, 1], (5, 1)))


def test_multi_step_loss_weights_the_query_loss_after_every_step(ep):
    cfg = dataclasses.replace(CFG, multi_step_loss=True, msl_epochs=10)
    maml, plain = make_maml(cfg, mlp), make_maml(CFG, mlp)
    p = _params()

    def after(k):  # mean query loss after k inner steps, adapted independently
        return np.mean([plain.task_loss(plain.adapt(p, ep.support_x[i], ep.support_y[i], steps=k)[0],
                                        ep.query_x[i], ep.query_y[i]) for i in range(ep.support_x.shape[0])])

    per_step = np.array([after(k) for k in range(1, cfg.inner_steps + 1)])
    loss, metrics = maml.meta_loss(p, ep, epoch=0)
    assert float(loss) == pytest.approx(per_step.mean(), rel=1e-5)
    assert float(metrics["outer/query_loss"]) == pytest.approx(per_step[-1], rel=1e-5)
    assert float(maml.meta_loss(p, ep, epoch=5)[0]) == pytest.approx(
        float(msl_weights(5, cfg.inner_steps, 10) @ per_step), rel=1e-5)
    assert float(maml.meta_loss(p, ep, epoch=10)[0]) == pytest.approx(float(plain.meta_loss(p, ep)[0]), rel=1e-6)


def test_first_order_until_switches_the_meta_gradient(ep):
    cfg = dataclasses.replace(CFG, inner_lr=0.3)
    with jax.enable_x64(True):  # the switch is exact: compare to float64 rounding
        p = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), _params())
        ep = jax.tree.map(lambda a: a.astype(jnp.float64) if a.dtype == jnp.float32 else a, ep)
        annealed = make_maml(dataclasses.replace(cfg, first_order_until=7), mlp)
        fo = _grad(make_maml(dataclasses.replace(cfg, first_order=True), mlp), p, ep)
        so = _grad(make_maml(cfg, mlp), p, ep)
        assert not np.allclose(fo["w2"], so["w2"], rtol=1e-3)
        _close(_grad(annealed, p, ep, 6), fo, rtol=1e-10, atol=1e-12)
        _close(_grad(annealed, p, ep, 7), so, rtol=1e-10, atol=1e-12)


VARIANTS = {
    "meta_sgd": dict(inner_lr_mode="per_param"),
    "lslr": dict(inner_lr_mode="per_layer_step"),
    "msl": dict(multi_step_loss=True, msl_epochs=100),
    "first_order_until": dict(first_order_until=100),
    "anil": dict(adapt_only="head", head=HEAD),
    "outer_clip": dict(outer_clip=0.5),
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_each_variant_learns_to_adapt_to_unseen_sinusoids(ts, variant):
    cfg = dataclasses.replace(CFG, epochs=300, **VARIANTS[variant])
    pools, norm = _pools(ts)
    maml = make_maml(cfg, mlp)
    keys = jax.random.PRNGKey(3)[None]
    ev = make_evaluator(maml, ts, pools, norm, jax.random.PRNGKey(9), targets_in_rad=False)
    _, h = train(maml, jax.vmap(mlp_init)(keys), ts, pools, norm, keys, epochs=cfg.epochs, eval_every=cfg.epochs,
                 evaluate=ev)
    before, after = h[-1]["test/before"][0], h[-1]["test/after"][0]
    var = float(np.var(np.asarray(ts.targets[30:])))
    # unseen tasks: 3 inner steps on 10 points must take the meta-model well below the targets' variance
    assert after < 0.6 * before and after < 0.3 * var, (before, after, var)


def test_learned_rates_are_checkpointed_and_a_resumed_run_equals_an_uninterrupted_one(ts, tmp_path):
    from learners.checkpoint import Checkpointer

    cfg = dataclasses.replace(CFG, inner_lr_mode="per_param", rates_outer_lr=0.05)
    maml = make_maml(cfg, mlp)
    pools, norm = _pools(ts)
    keys = jax.random.PRNGKey(7)[None]
    p0 = jax.vmap(lambda k: mlp_init(k, 8))(keys)
    ev = make_evaluator(maml, ts, pools, norm, jax.random.PRNGKey(9), targets_in_rad=False)
    kw = dict(eval_every=2, evaluate=ev, description={"run": "meta-sgd"})
    full, h_full = train(maml, p0, ts, pools, norm, keys, epochs=4, **kw)
    ck = Checkpointer(tmp_path / "ck", every=2)
    train(maml, p0, ts, pools, norm, keys, epochs=2, checkpointer=ck, **kw)
    resumed, h_res = train(maml, p0, ts, pools, norm, keys, epochs=4, checkpointer=ck, **kw)
    ck.close()
    assert not np.allclose(full.params["log_inner_lr"]["w2"], np.log(cfg.inner_lr))
    _close(resumed.params, full.params, rtol=1e-6)
    assert h_res[-1]["test/after"] == pytest.approx(h_full[-1]["test/after"], rel=1e-5)


def test_second_order_meta_gradient_through_an_inner_adam_is_finite(ep):
    """A parameter whose gradient is exactly 0 (a dead unit) has Adam's v = 0,
    where sqrt(v) has an infinite derivative: without a term inside the root its second-order meta-gradient is
    NaN, the outer step spreads it, and meta-training with an Adam inner loop is NaN from its first epoch."""
    def predict(p, x):  # the MLP, and a unit whose output is multiplied by 0: its gradient is 0, not absent
        return mlp(p, x) + 0.0 * jnp.tanh(p["dead"]).sum()

    maml = make_maml(dataclasses.replace(CFG, inner_optimizer="adam", inner_steps=3, inner_lr=1e-3), predict)
    g = _grad(maml, _params() | {"dead": jnp.ones(3)}, ep)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(g))
    assert max(float(jnp.abs(x).max()) for x in jax.tree.leaves(g)) > 0
